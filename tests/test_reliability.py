"""Reliability core (issue 17): an OSError is one line and exit 1 with no temporaries left,
durable writes (fsync before and after each rename), owner files that judge staleness by host,
pid and start time, per-home manifests, per-panorama progress, and the dataset's identity
(generator code, Blender version) with its golden-hash guard.

The Blender checks (marked slow) render one tiny home at 32 x 16, 2 samples: a reference run, a
run on a "full disk" (the durable writers' fault hook) and its resume, a damaged home's resume.
"""
import errno
import hashlib
import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cuboidmaps import durable, hdrio, owner, provenance, schema
from cuboidmaps.cli import main
from cuboidmaps.datasets.synthetic import generate as gen
from cuboidmaps.datasets.synthetic import progress
from cuboidmaps.errors import os_error_line

GOLDEN = Path(__file__).parent / "golden" / "synth_tiny.json"
#: one home of the tiny preset at the smallest size that still renders every surface kind
TINY = dict(preset="tiny", homes=1, resolution=32, samples=2)
TINY_FLAGS = ["--preset", "tiny", "--homes", "1", "--resolution", "32", "--samples", "2", "--workers", "1",
              "--no-progress"]


def tree_hashes(root: Path) -> dict:
    """sha256 of every file under root but the run log (its times and pids differ by run)."""
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != gen.LOG_NAME}


def leftovers(root: Path) -> list[str]:
    """Temporary files and folders anywhere under root (names that start with '.')."""
    return sorted(p.relative_to(root).as_posix() for p in root.rglob(".*"))


# ---------------------------------------------------------------- durable writes
def test_durable_write_fsyncs_the_file_before_the_rename_and_the_folder_after(tmp_path, monkeypatch):
    calls = []
    real_fsync, real_replace, real_open = os.fsync, os.replace, os.open
    fds = {}

    def rec_open(path, flags, *a, **k):
        fd = real_open(path, flags, *a, **k)
        fds[fd] = Path(path)
        return fd

    def rec_fsync(fd):
        calls.append(("fsync", fds.get(fd)))
        return real_fsync(fd)

    def rec_replace(src, dst):
        calls.append(("replace", Path(dst)))
        return real_replace(src, dst)

    monkeypatch.setattr(os, "open", rec_open)
    monkeypatch.setattr(os, "fsync", rec_fsync)
    monkeypatch.setattr(os, "replace", rec_replace)
    target = tmp_path / "sub" / "a.json"
    schema.write_json(target, {"b": 1, "a": [1.5]})
    kinds = [c[0] for c in calls]
    i = kinds.index("replace")
    assert calls[i][1] == target
    assert any(k == "fsync" and p is not None and p.name.startswith(".a.json.") for k, p in calls[:i])
    assert ("fsync", tmp_path / "sub") in calls[i + 1:]
    assert target.read_text() == '{\n "a": [\n  1.5\n ],\n "b": 1\n}\n'
    assert leftovers(tmp_path) == []


def test_a_full_disk_keeps_the_old_file_names_the_path_and_leaves_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "x.json"
    schema.write_json(target, {"old": True})
    monkeypatch.setenv(durable.FAULT_ENV, "0")
    monkeypatch.setattr(durable, "_writes", 0)
    for write in (lambda: schema.write_json(target, {"new": True}),
                  lambda: hdrio.write_rgb(tmp_path / "x.exr", np.ones((2, 4, 3), np.float32)),
                  lambda: durable.append_line(tmp_path / "log.jsonl", "{}")):
        with pytest.raises(OSError) as e:
            write()
        assert e.value.errno == errno.ENOSPC and e.value.filename is not None
        assert os_error_line(e.value).endswith(": No space left on device")
    assert json.loads(target.read_text()) == {"old": True}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.json"]


def test_a_writer_failing_half_way_removes_its_temporary_and_a_log_never_ends_in_half_a_line(tmp_path, monkeypatch):
    with pytest.raises(OSError) as e:
        with durable.atomic_path(tmp_path / "big.bin") as tmp:
            tmp.write_bytes(b"x" * 100)
            raise OSError(errno.ENOSPC, "No space left on device")
    assert e.value.filename == str(tmp_path / "big.bin") and list(tmp_path.iterdir()) == []
    log = tmp_path / "runs.jsonl"
    durable.append_line(log, '{"a": 1}')
    real_write = os.write

    def short_then_full(fd, data):
        if len(data) > 3:
            return real_write(fd, bytes(data[:3]))  # a partial write, then the disk is full
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "write", short_then_full)
    with pytest.raises(OSError) as e:
        durable.append_line(log, '{"b": 2}')
    assert e.value.filename == str(log)
    monkeypatch.setattr(os, "write", real_write)
    assert log.read_text() == '{"a": 1}\n'


def test_an_os_error_is_one_line_naming_the_path_and_exit_1(tmp_path, capsys, monkeypatch):
    import cuboidmaps.validate as v

    def boom(args):
        raise PermissionError(errno.EACCES, "Permission denied", str(tmp_path / "locked"))

    # the real boundary: any command whose function raises OSError (register binds v.main)
    monkeypatch.setattr(v, "main", boom)
    rc = main(["validate", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 1 and err == f"cuboidmaps validate: error: {tmp_path / 'locked'}: Permission denied\n"
    assert os_error_line(OSError(errno.EXDEV, "Invalid cross-device link", "a", None, "b")) == \
        "a -> b: Invalid cross-device link"
    assert "did not name the file" in os_error_line(OSError(errno.ENOSPC, "No space left on device"))


def _read_only(folder: Path):
    """Make `folder` unwritable even for root (chattr +i) or, for other users, chmod 555.
    Returns the undo function, or None where neither works."""
    folder.mkdir()
    if os.geteuid() != 0:
        folder.chmod(0o555)
        return lambda: folder.chmod(0o755)
    if shutil.which("chattr") and subprocess.run(["chattr", "+i", str(folder)], capture_output=True).returncode == 0:
        return lambda: subprocess.run(["chattr", "-i", str(folder)], check=True)
    return None


def test_synth_into_a_read_only_folder_is_one_line_and_exit_1(tmp_path, capsys):
    ro = tmp_path / "ro"
    undo = _read_only(ro)
    if undo is None:
        pytest.skip("no way to make a read-only folder here (root without chattr)")
    try:
        rc = main(["synth", "--out", str(ro / "ds"), *TINY_FLAGS])
    finally:
        undo()
    err = capsys.readouterr().err
    assert rc == 1 and len(err.splitlines()) == 1 and "Traceback" not in err
    assert err.startswith(f"cuboidmaps synth: error: {ro / 'ds'}: ")
    assert list(ro.iterdir()) == []


# ---------------------------------------------------------------- owners of temporaries
def test_a_temporary_is_stale_only_when_its_owner_is_certainly_gone(tmp_path):
    me = owner.this_process()
    assert me["pid"] == os.getpid() and me["start"] == owner.process_start(os.getpid())
    assert not owner.owner_gone(me)
    assert owner.owner_gone({**me, "pid": 999999999})  # dead pid
    if me["start"] is not None:  # the same pid with another start time: a reused pid
        assert owner.owner_gone({**me, "start": me["start"] + 1})
    if me["boot"] is not None:  # an earlier boot of this host
        assert owner.owner_gone({**me, "boot": "another-boot"})
    assert not owner.owner_gone({**me, "host": socket.gethostname() + "-other", "pid": 999999999})
    assert owner.owner_gone({**me, "host": "elsewhere", "released": True})
    d = tmp_path / f".tmp-home0000-{os.getpid()}"
    d.mkdir()
    assert not owner.folder_stale(d)  # no owner file yet: the pid of its name, alive
    owner.write_owner(d)
    assert owner.read_owner(d)["pid"] == os.getpid() and not owner.folder_stale(d)
    (d / owner.OWNER_JSON).write_text(json.dumps({**me, "pid": 999999999}))
    assert owner.folder_stale(d)
    (d / owner.OWNER_JSON).write_text(json.dumps({**me, "host": "node17", "pid": 1}))
    assert not owner.folder_stale(d)
    assert not owner.folder_stale(tmp_path / "not-a-pid-name")


def _fake_panorama(tmp: Path, cam: str, value: float = 1.0) -> None:
    d = tmp / schema.PANOS_DIR / cam
    d.mkdir(parents=True)
    (d / "rgb.exr").write_bytes(bytes([int(value)]) * 10)


def test_claim_keeps_whole_panoramas_of_a_gone_owner_and_never_touches_a_live_or_remote_one(tmp_path):
    ds = tmp_path
    schema.write_json(ds / schema.DATASET_JSON, {"name": "x"})
    homes = ds / schema.HOMES_DIR
    mark = progress._job_mark(ds)
    dead = homes / ".tmp-home0000-999999998"
    _fake_panorama(dead, "pano00")
    _fake_panorama(dead, "pano01")
    (dead / schema.PANOS_DIR / ".tmp-pano02").mkdir()  # half-written panorama
    (dead / "render-2.exr").write_bytes(b"half")  # scratch render
    (dead / owner.OWNER_JSON).write_text(json.dumps({**owner.this_process(), "pid": 999999998, "job": mark}))
    poorer = homes / ".tmp-home0000-999999997"
    _fake_panorama(poorer, "pano00")
    (poorer / owner.OWNER_JSON).write_text(json.dumps({**owner.this_process(), "pid": 999999997, "job": mark}))
    remote = homes / ".tmp-home0000-12"
    _fake_panorama(remote, "pano00")
    (remote / owner.OWNER_JSON).write_text(json.dumps({"host": "node17", "pid": 12, "job": mark}))
    other_home = homes / ".tmp-home0001-999999996"
    other_home.mkdir()
    mine, whole = progress.claim(ds, "home0000")
    assert mine.name == f".tmp-home0000-{os.getpid()}" and whole == ["pano00", "pano01"]
    assert sorted(p.name for p in (mine / schema.PANOS_DIR).iterdir()) == ["pano00", "pano01"]
    assert sorted(p.name for p in mine.iterdir()) == [owner.OWNER_JSON, schema.PANOS_DIR]
    assert owner.read_owner(mine)["pid"] == os.getpid()
    assert not dead.exists() and not poorer.exists() and remote.exists() and other_home.exists()
    # a temporary of another dataset identity is not reused
    schema.write_json(ds / schema.DATASET_JSON, {"name": "y"})
    (mine / owner.OWNER_JSON).write_text(json.dumps({**owner.this_process(), "pid": 999999995, "job": mark}))
    assert progress.tidy_stale(ds) == {"removed": [mine.name, other_home.name], "kept": {}}
    assert [p.name for p in homes.iterdir()] == [remote.name]


def test_the_manifest_finds_a_changed_missing_or_extra_file(tmp_path):
    home = tmp_path / "home0000"
    _fake_panorama(home, "pano00", 1)
    _fake_panorama(home, "pano01", 2)
    schema.write_json(home / schema.HOME_JSON, {"id": "home0000"})
    man = progress.write_manifest(home)
    assert sorted(man["files"]) == ["home.json", "panos/pano00/rgb.exr", "panos/pano01/rgb.exr"]
    assert progress.check_manifest(home) == [] and progress.check_manifest(home, "sizes") == []
    f = home / "panos" / "pano01" / "rgb.exr"
    f.write_bytes(b"\x09" * 10)  # same size, other bytes: only the hashes see it
    assert progress.check_manifest(home) == ["panos/pano01/rgb.exr"] and progress.check_manifest(home, "sizes") == []
    f.write_bytes(b"")  # an empty file after a power loss
    assert progress.check_manifest(home, "sizes") == ["panos/pano01/rgb.exr"]
    (home / "stray.txt").write_text("x")
    (home / "home.json").unlink()
    assert progress.check_manifest(home) == ["home.json", "panos/pano01/rgb.exr", "stray.txt"]
    (home / progress.MANIFEST_JSON).write_text("{")
    assert progress.check_manifest(home) == [progress.MANIFEST_JSON]


def test_finishing_a_home_keeps_its_owner_file_until_the_rename_and_a_resume_drops_a_stray_one(tmp_path):
    ds = tmp_path
    schema.write_json(ds / schema.DATASET_JSON, {"name": "x"})
    tmp, whole = progress.claim(ds, "home0000")
    assert whole == [] and (tmp / owner.OWNER_JSON).exists()
    _fake_panorama(tmp, "pano00")
    final = ds / schema.HOMES_DIR / "home0000"
    assert progress.finish_home(tmp, final) == "rendered"
    assert not tmp.exists() and sorted(p.name for p in final.iterdir()) == [progress.MANIFEST_JSON, "panos"]
    # killed right after the rename, before the owner file went: the resume removes it
    owner.write_owner(final)
    whole_homes, damaged = gen.check_homes(ds, 1, "hashes")
    assert whole_homes == ["home0000"] and damaged == {} and not (final / owner.OWNER_JSON).exists()


def test_a_damaged_home_is_set_aside_with_only_its_matching_panoramas(tmp_path):
    ds = tmp_path
    schema.write_json(ds / schema.DATASET_JSON, {"name": "x"})
    home = ds / schema.HOMES_DIR / "home0000"
    _fake_panorama(home, "pano00", 1)
    _fake_panorama(home, "pano01", 2)
    schema.write_json(home / schema.HOME_JSON, {"id": "home0000"})
    progress.write_manifest(home)
    (home / "panos" / "pano01" / "rgb.exr").write_bytes(b"")
    whole_homes, damaged = gen.check_homes(ds, 1, "sizes")
    assert whole_homes == [] and damaged == {"home0000": ["panos/pano01/rgb.exr"]} and not home.exists()
    tmp = ds / schema.HOMES_DIR / f".tmp-home0000-{os.getpid()}"
    assert owner.read_owner(tmp)["released"] is True and progress.whole_panoramas(tmp) == ["pano00"]
    assert sorted(p.name for p in tmp.iterdir()) == [owner.OWNER_JSON, "panos"]
    mine, whole = progress.claim(ds, "home0000")  # the next job takes it over at once
    assert whole == ["pano00"] and owner.read_owner(mine).get("released") is None


def test_synth_threads_and_verify_flags_are_checked(tmp_path, capsys):
    for argv in (["--threads", "0"], ["--verify", "crc"]):
        assert main(["synth", "--out", str(tmp_path / "x"), *TINY_FLAGS, *argv]) == 2
        assert argv[0] in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


# ---------------------------------------------------------------- identity
def test_the_source_digest_follows_code_not_comments(tmp_path):
    a = tmp_path / "a.py"
    a.write_text('"""Doc."""\nimport os\n\n\ndef f(x):\n    """What f does."""\n    return x + 1  # why\n')
    base = provenance._code_tokens(a)
    a.write_text('"""Other words."""\nimport os\n# a comment\n\ndef f(x):\n    """Else."""\n\n    return x + 1\n')
    assert provenance._code_tokens(a) == base
    a.write_text('"""Doc."""\nimport os\n\n\ndef f(x):\n    """What f does."""\n    return x + 2\n')
    assert provenance._code_tokens(a) != base
    src = gen.generator_source()
    for f in ("datasets/synthetic/render_job.py", "datasets/synthetic/plan.py", "datasets/synthetic/scene.py",
              "datasets/synthetic/settings.py", "cuboidmaps/hdrio.py", "cuboidmaps/blender.py"):
        assert f in src["files"], f
    assert "datasets/synthetic/cli.py" not in src["files"] and len(src["digest"]) == 16


def test_a_folder_made_by_other_generator_code_or_blender_is_refused(tmp_path):
    cfg = gen.resolve_config(**TINY)
    ident = cfg.identity()
    assert ident["source"] == gen.generator_source()["digest"] and ident["blender"] == provenance.package_version("bpy")
    out = tmp_path / "ds"
    out.mkdir()
    meta = gen.dataset_meta(cfg).to_json()
    for key, other in (("source", "0" * 16), ("blender", "4.2.0")):
        changed = json.loads(json.dumps(meta))
        changed["generator"][key] = other
        schema.write_json(out / schema.DATASET_JSON, changed)
        with pytest.raises(gen.UsageError) as e:
            gen.check_output(out, cfg)
        assert f"{key} {json.dumps(other)} here" in str(e.value)
    schema.write_json(out / schema.DATASET_JSON, meta)
    assert gen.check_output(out, cfg) is True


# ---------------------------------------------------------------- Cycles (slow)
@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run of TINY through the command line."""
    out = tmp_path_factory.mktemp("reliability") / "reference"
    r = subprocess.run([sys.executable, "-m", "cuboidmaps", "synth", "--out", str(out), *TINY_FLAGS],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out, json.loads(r.stdout)


def _synth(out: Path, env_extra: dict | None = None, *flags) -> subprocess.CompletedProcess:
    env = dict(os.environ, **(env_extra or {}))
    return subprocess.run([sys.executable, "-m", "cuboidmaps", "synth", "--out", str(out), *TINY_FLAGS, *flags],
                          capture_output=True, text=True, env=env)


@pytest.mark.slow
def test_a_full_disk_keeps_whole_panoramas_and_the_retry_renders_only_the_missing_ones(reference, tmp_path):
    ref, ref_summary = reference
    n = ref_summary["panoramas_rendered"]
    assert n >= 3
    out = tmp_path / "full"
    # every process may make 7 durable writes: the owner file and one panorama's five files,
    # then the disk is "full" half-way through the next panorama (each retry gets further)
    r = _synth(out, {durable.FAULT_ENV: "7"})
    assert r.returncode == 1 and "Traceback" not in r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and "No space left on device" in lines[0] and "home0000" in lines[0], r.stderr
    s = json.loads(r.stdout)
    kept = s["progress_kept"]
    assert s["retried"] == [{"home": "home0000", "attempts": 3}] and list(kept.values()) == [3]
    tmp = out / "homes" / next(iter(kept))
    assert progress.whole_panoramas(tmp) == ["pano00", "pano01", "pano02"]
    assert sorted(p.name for p in tmp.iterdir()) == [owner.OWNER_JSON, "panos"]
    assert [p.name for p in (tmp / "panos").iterdir() if p.name.startswith(".")] == []
    log = [json.loads(x) for x in (out / gen.LOG_NAME).read_text().splitlines()]
    assert [x["ok"] for x in log] == [False]
    r2 = _synth(out)
    assert r2.returncode == 0, r2.stderr
    s2 = json.loads(r2.stdout)
    assert (s2["panoramas_rendered"], s2["panoramas_reused"]) == (n - 3, 3)
    assert leftovers(out) == [] and tree_hashes(out) == tree_hashes(ref)


@pytest.mark.slow
def test_a_home_that_fails_its_manifest_is_completed_again_with_the_same_bytes(reference, tmp_path):
    ref, _ = reference
    out = tmp_path / "damaged"
    shutil.copytree(ref, out)
    depth = out / "homes" / "home0000" / "panos" / "pano01" / "depth.exr"
    depth.write_bytes(depth.read_bytes()[:-7])  # a short file, as a power loss leaves
    r = _synth(out)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["damaged"] == {"home0000": ["panos/pano01/depth.exr"]}
    assert s["panoramas_rendered"] == 1 and s["rendered"] == 1
    assert leftovers(out) == [] and tree_hashes(out) == tree_hashes(ref)
    again = _synth(out)
    assert json.loads(again.stdout)["skipped"] == 1


def golden_record(out: Path, cfg) -> dict:
    """What tests/golden/synth_tiny.json holds: the identity and a digest of every file's hash."""
    digest = hashlib.sha256(json.dumps(tree_hashes(out), sort_keys=True).encode()).hexdigest()
    return {"identity": cfg.identity(), "tree_digest": digest, "config": TINY}


@pytest.mark.slow
def test_golden_the_tiny_presets_bytes_change_only_with_a_new_identity(reference):
    ref, _ = reference
    have = golden_record(ref, gen.resolve_config(**TINY))
    how = (f"regenerate it with: CUBOIDMAPS_UPDATE_GOLDEN=1 .venv/bin/pytest {Path(__file__).name} -k golden "
           f"(and commit {GOLDEN.relative_to(Path(__file__).parent.parent)})")
    if os.environ.get("CUBOIDMAPS_UPDATE_GOLDEN") == "1":
        GOLDEN.parent.mkdir(exist_ok=True)
        schema.write_json(GOLDEN, have)
    want = json.loads(GOLDEN.read_text())
    if want["identity"] == have["identity"]:
        assert want["tree_digest"] == have["tree_digest"], (
            "the tiny preset's bytes changed but the dataset identity did not: something that makes "
            "the bytes is missing from the identity (a module outside generate.SOURCE_MODULES' imports, a "
            "library version); add it to the identity, then " + how)
    else:
        changed = sorted(k for k in set(want["identity"]) | set(have["identity"])
                         if want["identity"].get(k) != have["identity"].get(k))
        pytest.fail(f"the dataset identity changed ({', '.join(changed)}): the golden file is stale; {how}")
