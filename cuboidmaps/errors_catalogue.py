"""The errors catalogue: every place the tools raise a `CuboidmapsError` (or a subclass:
`UsageError`, `ExrError`, `BlenderJobError`), read from the source, and the recorder that tells
which of them the tests raise.

    python -m cuboidmaps.errors_catalogue            # rewrite docs/errors.md from the source
    python -m cuboidmaps.errors_catalogue --check    # exit 1 if docs/errors.md is out of date

A raise site is a call `CuboidmapsError(path, field, message)` (any subclass, bare or as
`errors.X(...)`) or `X.from_problems(problems)` in the packages' source. Its key
`module:function#n` (n: the site's order inside that function) survives edits elsewhere in the
file and in other functions, so the committed catalogue changes only where errors change. It
does not survive a raise added, removed or moved inside the same function: the sites after it
in that function are renumbered (`f#2` becomes `f#3`). That is on purpose: the key stays short
and readable, and the change cannot slip through, since `--check` fails and names every key
whose error changed, and a test that names a shifted key fails on its message. After such an
edit, regenerate the doc and update the tests' keys of that one function. The catalogue reads
source text only (`ast`): it imports no stage.

The recorder also counts errors raised in child processes: `cuboidmaps.blender.run_job` asks
its child (`cuboidmaps.blender_job`) to record while a Recorder is installed in the parent (the
child installs one when blender_job.CHILD_SITES_ENV names a file, and writes the sites it raised
there at exit), then hands them to the parent's recorders (`add_raised`). Neither imports this
module by an import statement (it would enter the synthetic dataset's source identity). Ray
tasks run their jobs in Ray's worker processes, where nothing records: the tests use the serial
and local executors.
"""
from __future__ import annotations

import argparse
import ast
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

#: The package folders (installed as cuboidmaps.<name> except the kernel itself), in layer order.
PACKAGE_DIRS = ("cuboidmaps", "datasets", "labeling", "baselines", "metrics", "userstudy")
ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "errors.md"
BASE_ERRORS = ("CuboidmapsError",)
EXIT_CODE = {"UsageError": 2}  # every other class exits 1 (cuboidmaps.cli)


@dataclass(frozen=True)
class Site:
    """One raise site. `file` relative to the repository root; `first_line`..`last_line` the
    call's source lines; `path`, `field`, `message` the call's arguments as source text, with
    f-string fields shown as {expression}."""

    key: str
    file: str
    function: str
    error: str
    first_line: int
    last_line: int
    path: str
    field: str
    message: str

    @property
    def exit_code(self) -> int:
        return EXIT_CODE.get(self.error, 1)


def _source_files(root: Path = ROOT) -> list[Path]:
    files = []
    for d in PACKAGE_DIRS:
        files += sorted(p for p in (root / d).rglob("*.py") if "__pycache__" not in p.parts)
    return files


def _module_name(path: Path, root: Path) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts if parts[0] == "cuboidmaps" else ["cuboidmaps", *parts])


def _text(node: ast.AST | None) -> str:
    """Source-like text of an argument: strings as themselves, f-strings with {expression}."""
    if node is None:
        return ""
    if isinstance(node, ast.Constant):
        return "" if node.value is None else str(node.value)
    if isinstance(node, ast.JoinedStr):
        out = []
        for v in node.values:
            if isinstance(v, ast.Constant):
                out.append(str(v.value))
            else:
                out.append("{" + ast.unparse(v.value) + "}")
        return "".join(out)
    return "{" + ast.unparse(node) + "}"


def _error_classes(trees: dict[Path, ast.Module]) -> set[str]:
    """CuboidmapsError and every class in the source deriving from it (by name, to a fixpoint)."""
    names = set(BASE_ERRORS)
    changed = True
    while changed:
        changed = False
        for tree in trees.values():
            for node in ast.walk(tree):
                if isinstance(node, ast.ClassDef) and node.name not in names:
                    bases = {b.id if isinstance(b, ast.Name) else getattr(b, "attr", None) for b in node.bases}
                    if bases & names:
                        names.add(node.name)
                        changed = True
    return names


def _called_class(call: ast.Call, classes: set[str]) -> tuple[str, bool] | None:
    """(class name, is from_problems) when `call` constructs one of `classes`."""
    f = call.func
    if isinstance(f, ast.Name) and f.id in classes:
        return f.id, False
    if isinstance(f, ast.Attribute):
        if f.attr in classes:
            return f.attr, False
        if f.attr == "from_problems":
            owner = f.value
            name = owner.id if isinstance(owner, ast.Name) else getattr(owner, "attr", None)
            if name in classes:
                return name, True
    return None


class _Visitor(ast.NodeVisitor):
    def __init__(self, classes: set[str]):
        self.classes = classes
        self.stack: list[str] = []
        self.found: list[tuple[str, ast.Call, str, bool]] = []

    def _scope(self, node):
        self.stack.append(node.name)
        self.generic_visit(node)
        self.stack.pop()

    visit_FunctionDef = visit_AsyncFunctionDef = visit_ClassDef = _scope

    def visit_Call(self, node: ast.Call):
        hit = _called_class(node, self.classes)
        if hit:
            self.found.append((".".join(self.stack) or "<module>", node, *hit))
        self.generic_visit(node)


def _problem_messages(func_node: ast.AST) -> list[str]:
    """The `Problem(path, field, message)` calls lexically inside a function, as 'field: message'."""
    out = []
    for n in ast.walk(func_node):
        if isinstance(n, ast.Call) and getattr(n.func, "id", getattr(n.func, "attr", None)) == "Problem":
            args = list(n.args) + [None] * 3
            kw = {k.arg: k.value for k in n.keywords}
            field, message = kw.get("field", args[1]), kw.get("message", args[2])
            out.append(f"{_text(field)}: {_text(message)}" if _text(field) else _text(message))
    return out


_PARSED: dict[tuple[str, int, int], ast.Module] = {}  # (file, mtime_ns, size): its tree, parsed once


def _parse(path: Path) -> ast.Module:
    st = path.stat()
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key not in _PARSED:
        _PARSED[key] = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    return _PARSED[key]


def collect_sites(root: Path = ROOT) -> list[Site]:
    """Every raise site in the packages' source, in file then line order."""
    trees = {p: _parse(p) for p in _source_files(root)}
    classes = _error_classes(trees)
    sites = []
    for path, tree in trees.items():
        module = _module_name(path, root)
        v = _Visitor(classes)
        v.visit(tree)
        functions = {".".join(q): n for q, n in _qualified_functions(tree)}
        ordinal: dict[str, int] = {}
        for function, call, cls, from_problems in v.found:
            if module == "cuboidmaps.errors" and function.startswith("CuboidmapsError"):
                continue  # the class's own constructor helper, not a raise site
            ordinal[function] = ordinal.get(function, 0) + 1
            if from_problems:
                fn = functions.get(function)
                msgs = _problem_messages(fn) if fn is not None else []
                p_text, f_text = "(each problem's path)", "(each problem's field)"
                m_text = ("one line per collected problem: " + " | ".join(msgs)) if msgs else \
                    "one line per collected problem (" + ast.unparse(call.args[0] if call.args else call) + ")"
            else:
                args = list(call.args) + [None] * 3
                kw = {k.arg: k.value for k in call.keywords}
                p_text = _text(kw.get("path", args[0]))
                f_text = _text(kw.get("field", args[1]))
                m_text = _text(kw.get("message", args[2]))
            sites.append(Site(f"{module}:{function}#{ordinal[function]}", str(path.relative_to(root)), function, cls,
                              call.lineno, call.end_lineno or call.lineno, p_text, f_text, m_text))
    return sites


def _qualified_functions(tree: ast.Module):
    stack: list[tuple[list[str], ast.AST]] = [([], tree)]
    while stack:
        prefix, node = stack.pop()
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                q = prefix + [child.name]
                yield q, child
                stack.append((q, child))
            else:
                stack.append((prefix, child))


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ").strip()


def render_markdown(sites: list[Site]) -> str:
    """docs/errors.md: a table per module of every raise site (key, class and exit code, field,
    message, path) and the totals."""
    lines = [
        "# Errors the tools raise",
        "",
        "Generated from the source by `python -m cuboidmaps.errors_catalogue`; do not edit by hand",
        "(`tests/test_errors_catalogue.py` fails when this file and the source disagree: rerun the",
        "command and commit the result).",
        "",
        "Every error is a `CuboidmapsError(path, field, message)` or a subclass. The command line",
        "prints each problem as one line `cuboidmaps COMMAND: error: PATH: FIELD: MESSAGE` (empty parts",
        "left out) and exits 2 for a `UsageError`, 1 for any other (`cuboidmaps/cli.py`); no traceback,",
        "no partial output. `{...}` in a message is filled in at run time. A site's key is",
        "`module:function#n`, n its order in the function: a raise added, removed or moved inside a",
        "function renumbers the sites after it in that function (and only there); `--check` then",
        "fails and names the keys whose error changed. The test session's recorder",
        "(tests/conftest.py) prints how many sites the tests raised (errors raised inside Blender",
        "child processes included) and writes the list of those they did not to",
        "`.pytest_cache/v/cuboidmaps/errors_uncovered`.",
        "",
        f"{len(sites)} raise sites in {len({s.file for s in sites})} modules; "
        f"{sum(s.exit_code == 2 for s in sites)} are usage errors (exit 2).",
        "",
    ]
    by_file: dict[str, list[Site]] = {}
    for s in sites:
        by_file.setdefault(s.file, []).append(s)
    for file, group in by_file.items():
        lines += [f"## `{file}`", "", "| key | error (exit) | field | message | path |", "|---|---|---|---|---|"]
        for s in group:
            lines.append(f"| `{s.key.split(':', 1)[1]}` | {s.error} ({s.exit_code}) | {_cell(s.field)} | "
                         f"{_cell(s.message)} | {_cell(s.path)} |")
        lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------------- recording raised sites
_INSTALLED: list["Recorder"] = []  # the recorders installed in this process, outermost first


def recording() -> bool:
    """Whether a Recorder is installed in this process (run_job then asks its child to record)."""
    return bool(_INSTALLED)


def add_raised(sites) -> None:
    """Give every installed recorder raise sites recorded elsewhere (a child process's):
    an iterable of (file, line)."""
    sites = {(str(f), int(n)) for f, n in sites}
    for rec in list(_INSTALLED):
        with rec._lock:
            rec.raised |= sites


class Recorder:
    """Records the raise site of every CuboidmapsError constructed while installed: the
    constructing frame's (file, line), mapped to catalogue keys by the call's line range; and
    the sites that child processes report through `add_raised`."""

    def __init__(self, sites: list[Site] | None = None, root: Path = ROOT):
        self.sites = sites  # read from the source when first needed
        self.root = root
        self.raised: set[tuple[str, int]] = set()
        self._lock = threading.Lock()
        self._original = None

    def install(self) -> None:
        from .errors import CuboidmapsError
        original = self._original = CuboidmapsError.__init__
        from_problems_code = CuboidmapsError.from_problems.__func__.__code__
        recorder = self

        def recording_init(self, *args, **kwargs):
            own = sys._getframe(0).f_code  # shared by every Recorder's wrapper: nested ones are skipped
            frame = sys._getframe(1)
            while frame is not None and (frame.f_code is from_problems_code or frame.f_code is own
                                         or frame.f_code.co_name == "__init__"
                                         and isinstance(frame.f_locals.get("self"), CuboidmapsError)):
                frame = frame.f_back  # from_problems, or a subclass's constructor: its caller raised
            if frame is not None:
                with recorder._lock:
                    recorder.raised.add((frame.f_code.co_filename, frame.f_lineno))
            original(self, *args, **kwargs)

        CuboidmapsError.__init__ = recording_init
        _INSTALLED.append(self)

    def uninstall(self) -> None:
        if self._original is not None:
            from .errors import CuboidmapsError
            CuboidmapsError.__init__ = self._original
            self._original = None
            if self in _INSTALLED:
                _INSTALLED.remove(self)

    def raised_keys(self) -> set[str]:
        """Catalogue keys of the sites raised so far."""
        if self.sites is None:
            self.sites = collect_sites(self.root)
        by_file: dict[str, list[Site]] = {}
        for s in self.sites:
            by_file.setdefault(str((self.root / s.file).resolve()), []).append(s)
        keys = set()
        for filename, line in self.raised:
            for s in by_file.get(str(Path(filename).resolve()), ()):
                if s.first_line <= line <= s.last_line:
                    keys.add(s.key)
        return keys


def _rows(text: str) -> dict[str, str]:
    """'file:key' -> the rest of its table row, for every site row of a rendered catalogue."""
    rows, file = {}, ""
    for line in text.splitlines():
        if line.startswith("## `"):
            file = line[4:].rstrip("`")
        elif line.startswith("| `"):
            key, rest = line[3:].split("` |", 1)
            rows[f"{file}:{key}"] = rest.strip(" |")
    return rows


def key_changes(old_text: str, new_text: str) -> list[str]:
    """The sites whose key is new, gone, or now names another error (a raise added above it in
    its function renumbers it), between two renderings of the catalogue: one line each."""
    old, new = _rows(old_text), _rows(new_text)
    out = [f"{k}: new: {new[k]}" for k in new if k not in old]
    out += [f"{k}: gone (was: {old[k]})" for k in old if k not in new]
    out += [f"{k}: now {new[k]} (was: {old[k]})" for k in new if k in old and old[k] != new[k]]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m cuboidmaps.errors_catalogue", description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="exit 1 if docs/errors.md differs from the source")
    p.add_argument("--out", default=str(DOC), help="where to write (default docs/errors.md)")
    args = p.parse_args(argv)
    text = render_markdown(collect_sites())
    out = Path(args.out)
    if args.check:
        old = out.read_text(encoding="utf-8") if out.is_file() else ""
        if old != text:
            print(f"{out}: out of date; run python -m cuboidmaps.errors_catalogue", file=sys.stderr)
            for line in key_changes(old, text):
                print(f"  {line}", file=sys.stderr)
            return 1
        return 0
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(out)
    print(f"{out}: {text.count(chr(10) + '| `')} raise sites")
    return 0


if __name__ == "__main__":
    sys.exit(main())
