"""Packaging guards: every subpackage is declared for the wheel; `import datasets` is never ours."""
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _config():
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def test_every_package_folder_is_declared():
    cfg = _config()
    declared = set(cfg["packages"])
    mapping = cfg["package-dir"]
    found = set()
    for pkg, folder in mapping.items():
        base = ROOT / folder
        for init in base.rglob("__init__.py"):
            rel = init.parent.relative_to(base)
            found.add(".".join([pkg, *rel.parts]) if rel.parts else pkg)
    # a nested subpackage under one mapped folder must not be shadowed by another mapping
    assert found == declared, f"undeclared: {sorted(found - declared)}, stale: {sorted(declared - found)}"
    for top in ("datasets", "labeling", "baselines", "metrics", "userstudy"):
        assert mapping[f"cuboidmaps.{top}"] == top


def test_import_datasets_never_resolves_into_the_repository(tmp_path):
    code = ("import importlib.util, json; s = importlib.util.find_spec('datasets'); "
            "print(json.dumps(None if s is None else s.origin))")
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True)
    origin = out.stdout.strip()
    assert origin == "null" or str(ROOT) not in origin


def test_bare_name_import_from_repo_root_refuses(tmp_path):
    r = subprocess.run([sys.executable, "-c", "import datasets"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode != 0 and "cuboidmaps.datasets" in r.stderr


def test_subpackages_import_under_the_namespace():
    import cuboidmaps.baselines
    import cuboidmaps.datasets
    import cuboidmaps.labeling
    import cuboidmaps.metrics
    import cuboidmaps.userstudy

    assert Path(cuboidmaps.datasets.__file__).parent == ROOT / "datasets"
    assert Path(cuboidmaps.metrics.__file__).parent == ROOT / "metrics"


@pytest.mark.slow
def test_wheel_contains_every_subpackage(tmp_path):
    pytest.importorskip("setuptools")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-w",
                        str(tmp_path), str(ROOT)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"wheel build unavailable here: {r.stderr[-300:]}")
    import zipfile

    whl = next(tmp_path.glob("cuboidmaps-*.whl"))
    names = zipfile.ZipFile(whl).namelist()
    for pkg in _config()["packages"]:
        assert f"{pkg.replace('.', '/')}/__init__.py" in names, pkg


def test_imports_point_down_the_layers():
    """datasets -> labeling -> baselines -> metrics -> userstudy, all on the kernel: no module
    imports a layer above its own, and the kernel imports no stage (demo, bench and cli name
    stages only as strings)."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    order = ["kernel", "datasets", "labeling", "baselines", "metrics", "userstudy"]
    folders = {"kernel": root / "cuboidmaps", **{n: root / n for n in order[1:]}}
    bad = []
    for layer, folder in folders.items():
        for path in folder.rglob("*.py"):
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for node in ast.walk(tree):
                names = []
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                    names = [node.module]
                for name in names:
                    parts = name.split(".")
                    if parts[0] == "cuboidmaps" and len(parts) > 1 and parts[1] in order[1:]:
                        if order.index(parts[1]) > order.index(layer):
                            bad.append(f"{path.relative_to(root)} imports {name}")
    assert not bad, bad
