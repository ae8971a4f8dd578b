"""The fault suite: `kill -9` of a real command at seeded random points, then a rerun, whose
output must hash the same as an uninterrupted run's (`cuboidmaps bench faults [--json]`).

Each stage is a `Scenario`: the smallest inputs that run it end to end (synth: the tiny preset,
1 home at 32x16, 1 sample, one Blender child; label, pair: the analytic dataset of
`cuboidmaps.testing`; train: the cuboid model, 2 epochs at 64x64 input; evaluate: the source
panorama and the ground truth rendered by Cycles at 16x12, 1 sample, one object). A trial:

1. copy the scenario's inputs to the same absolute path every time (outputs record their paths);
2. start the command (`cuboidmaps.cli.main(argv)`) in its own process group;
3. after a delay drawn uniformly from [0, 0.95 x the uninterrupted run's wall time) (seeded:
   `numpy.random.default_rng([seed, stage, trial])`), SIGKILL the whole group: the command and
   every Blender child it started, with no chance to clean up;
4. rerun the same command to completion and hash the output tree (`tree_digest`).

Commands are forked from a "zygote": one child process that imported every stage once (numpy,
torch, pandas, OpenEXR...) and forks a fresh process per command, so a trial costs the stage's
work rather than two seconds of imports, and the kill lands in the work. The zygote never
computes (a fork after torch ran its thread pools could hang), and each forked command is a
real process of its own group, killed as `kill -9 -PGID` would.

What the hash leaves out, and why (legitimately differs between two uninterrupted runs):
- `synth_runs.jsonl`: synth's run log, one line per attempt with its wall time and time stamp.
- JSON keys, Parquet columns and checkpoint (`.pt`) dict keys that are timings: names `seconds`, `*_seconds`, `seconds_*`,
  `time`, `wall*`, `*_per_second` (measured durations, never inputs of a later stage), and
  `*_now` (what this run did, e.g. label's `labelled_now`: a resumed run did less), and
  `code_version` (the git commit and "+dirty" state: it moves whenever anyone commits or edits
  a file while the suite runs, which in a shared working tree is all the time).
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import re
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

#: Files whose every run differs by design (see the module docstring).
EXCLUDED_NAMES = frozenset({"synth_runs.jsonl"})
#: Keys / columns holding measured durations.
TIMING_KEY = re.compile(r"^(seconds|time|wall.*|code_version)$|_seconds$|^seconds_|_per_second$|_now$")


# ---------------------------------------------------------------- hashing the output tree
def _strip_timings(obj):
    if isinstance(obj, dict):
        return {k: _strip_timings(v) for k, v in obj.items() if not TIMING_KEY.search(str(k))}
    if isinstance(obj, list):
        return [_strip_timings(v) for v in obj]
    return obj


def _canonical(obj, h) -> None:
    """Feed a checkpoint's content to the hash `h`: tensors and arrays by dtype, shape and
    bytes, dicts by sorted key (timing keys dropped), sequences in order, the rest by repr."""
    import torch

    if isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous()
        h.update(f"tensor{t.dtype}{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    elif isinstance(obj, np.ndarray):
        h.update(f"array{obj.dtype}{obj.shape}".encode())
        h.update(np.ascontiguousarray(obj).tobytes())
    elif isinstance(obj, dict):
        for k in sorted(obj, key=str):
            if not TIMING_KEY.search(str(k)):
                h.update(repr(k).encode())
                _canonical(obj[k], h)
    elif isinstance(obj, (list, tuple)):
        h.update(f"seq{len(obj)}".encode())
        for v in obj:
            _canonical(v, h)
    else:
        h.update(repr(obj).encode())


def file_digest(path: Path) -> str:
    """SHA-256 (hex) of one output file: its bytes, except JSON (timing keys dropped, then
    canonical JSON), Parquet (timing columns dropped, then every remaining value) and PyTorch
    checkpoints `.pt` (loaded; timing keys of the training history dropped)."""
    if path.suffix == ".pt":
        import torch

        h = hashlib.sha256()
        _canonical(torch.load(path, map_location="cpu", weights_only=False), h)  # our own files
        return h.hexdigest()
    if path.suffix == ".json":
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (ValueError, UnicodeDecodeError):
            return hashlib.sha256(path.read_bytes()).hexdigest()
        return hashlib.sha256(json.dumps(_strip_timings(data), sort_keys=True).encode()).hexdigest()
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        table = pq.read_table(path)
        keep = [c for c in table.column_names if not TIMING_KEY.search(c)]
        table = table.select(keep).replace_schema_metadata(None)
        h = hashlib.sha256(repr(table.schema).encode())
        for name in keep:
            h.update(name.encode())
            h.update(repr(table.column(name).to_pylist()).encode())
        return h.hexdigest()
    return hashlib.sha256(path.read_bytes()).hexdigest()


def tree_digest(roots: list[Path], base: Path) -> dict[str, str]:
    """{path relative to `base`: file_digest} of every file under `roots` (a missing root is an
    empty tree), excluding EXCLUDED_NAMES."""
    out = {}
    for root in roots:
        if not root.exists():
            continue
        for p in sorted(root.rglob("*")):
            if p.is_file() and p.name not in EXCLUDED_NAMES:
                out[str(p.relative_to(base))] = file_digest(p)
    return out


def tree_differences(a: dict[str, str], b: dict[str, str]) -> list[str]:
    """Human lines naming the files only in one tree or whose digests differ."""
    lines = [f"only in the reference: {k}" for k in sorted(set(a) - set(b))]
    lines += [f"only in the rerun: {k}" for k in sorted(set(b) - set(a))]
    lines += [f"differs: {k}" for k in sorted(set(a) & set(b)) if a[k] != b[k]]
    return lines


# ---------------------------------------------------------------- the zygote
class Zygote:
    """A child Python that imported every stage; `start(argv, log)` forks a command from it in
    its own process group and returns the pid, `wait(pid, timeout)` its exit code (negative: the
    signal that ended it), `kill(pid)` SIGKILLs its group."""

    def __init__(self):
        self.proc = subprocess.Popen([sys.executable, "-m", "cuboidmaps.metrics.faults_bench", "zygote"],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
        ready = self.proc.stdout.readline()
        if ready.strip() != "ready":
            raise RuntimeError(f"fault zygote did not start: {ready!r}")

    def start(self, argv: list[str], log: Path, cwd: Path) -> int:
        self.proc.stdin.write(json.dumps({"argv": argv, "log": str(log), "cwd": str(cwd)}) + "\n")
        self.proc.stdin.flush()
        return int(json.loads(self.proc.stdout.readline())["pid"])

    def wait(self, timeout: float | None = None) -> int | None:
        """The running command's exit code, or None if it is still running after `timeout`."""
        if timeout is not None:
            ready, _, _ = select.select([self.proc.stdout], [], [], max(timeout, 0.0))
            if not ready:
                return None
        return int(json.loads(self.proc.stdout.readline())["rc"])

    @staticmethod
    def kill(pid: int) -> None:
        try:
            os.killpg(pid, signal.SIGKILL)
        except ProcessLookupError:  # the group ended meanwhile
            pass

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=30)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _zygote_main() -> None:  # pragma: no cover - runs in the zygote process
    import importlib

    from cuboidmaps import cli
    for name in cli.COMMAND_MODULES:
        importlib.import_module(name)
    # what the stages import lazily, loaded once here so a forked command starts warm
    for name in ("torch", "torch._dynamo", "torch._inductor",  # torch.use_deterministic_algorithms imports these
                 "torchvision", "pandas", "pyarrow.parquet", "matplotlib.pyplot", "cv2", "OpenEXR",
                 "cuboidmaps.baselines.cuboid.report",
                 "cuboidmaps.labeling.label", "cuboidmaps.labeling.pairs", "cuboidmaps.baselines.cuboid.method",
                 "cuboidmaps.metrics.evaluate", "cuboidmaps.datasets.synthetic.generate"):
        importlib.import_module(name)
    print("ready", flush=True)
    for line in sys.stdin:
        req = json.loads(line)
        pid = os.fork()
        if pid == 0:
            os.setpgid(0, 0)
            fd = os.open(req["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            null = os.open(os.devnull, os.O_RDONLY)
            os.dup2(null, 0)
            os.dup2(fd, 1)
            os.dup2(fd, 2)
            os.chdir(req["cwd"])
            rc = 99
            try:
                rc = cli.main(req["argv"])
            except BaseException:  # a traceback is a finding: keep it in the log
                import traceback
                traceback.print_exc()
            finally:
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(rc)
        try:
            os.setpgid(pid, pid)  # also here, so the group exists before the driver can kill it
        except OSError:  # the child already did it (or already exited)
            pass
        print(json.dumps({"pid": pid}), flush=True)
        _, status = os.waitpid(pid, 0)
        print(json.dumps({"rc": os.waitstatus_to_exitcode(status)}), flush=True)


# ---------------------------------------------------------------- scenarios
@dataclass
class Scenario:
    """One stage under test. `prepare(inputs)` writes the inputs once into the folder `inputs`;
    `argv(work)` is the command on the copy `work`; `outputs(work)` the folders it writes."""

    name: str
    prepare: Callable[[Path], None]
    argv: Callable[[Path], list[str]]
    outputs: Callable[[Path], list[Path]]


def _analytic(inputs: Path, homes: int) -> Path:
    from cuboidmaps.testing import make_tiny_dataset
    return make_tiny_dataset(inputs / "ds", homes=homes)


def _labelled(inputs: Path, homes: int) -> Path:
    from cuboidmaps.labeling import label_stage
    root = _analytic(inputs, homes)
    label_stage.label_dataset(root, progress=False)
    return root


def _paired(inputs: Path, homes: int = 6) -> Path:
    from cuboidmaps.labeling import pair_stage
    root = _labelled(inputs, homes)
    pair_stage.pair_dataset(root, progress=False)
    return root


def _evaluate_inputs(inputs: Path) -> None:
    """The paired analytic dataset and the true maps as a predictions folder (the analytic homes
    have no generator scene; tests/test_evaluate.py does the same)."""
    from cuboidmaps.baselines import cli as bcli
    from cuboidmaps.baselines import method as mt
    from cuboidmaps.baselines import queries as qs

    root = _paired(inputs)
    pairs = root / "derived" / "pairs"
    qdf = qs.select_queries(qs.make_queries(root, pairs), 2)
    qs.write_queries(inputs / "queries.parquet", qdf)
    bcli.predict_queries("ground-truth", mt.get("cuboid-gt").create(), qs.to_query_objects(qdf, root, pairs),
                         inputs / "gt", progress=False)


SCENARIOS: dict[str, Scenario] = {s.name: s for s in (
    Scenario("synth", lambda i: i.mkdir(parents=True, exist_ok=True),
             lambda w: ["synth", "--out", str(w / "ds"), "--preset", "tiny", "--homes", "1", "--resolution", "32",
                        "--samples", "1", "--executor", "local", "--workers", "1", "--no-progress"],
             lambda w: [w / "ds"]),
    Scenario("label", lambda i: _analytic(i, 3), lambda w: ["label", str(w / "ds")],
             lambda w: [w / "ds" / "derived" / "labels"]),
    Scenario("pair", lambda i: _labelled(i, 3), lambda w: ["pair", str(w / "ds")],
             lambda w: [w / "ds" / "derived" / "pairs"]),
    Scenario("train", _paired,
             lambda w: ["train", str(w / "ds"), "--method", "cuboid", "--out", str(w / "run"), "--epochs", "2",
                        "--option", "input_size=64", "--option", "threads=1", "--option", "val_fraction=0",
                        "--option", "batch_size=4"],
             lambda w: [w / "run"]),
    Scenario("evaluate", _evaluate_inputs,
             lambda w: ["evaluate", str(w / "ds"), "--pairs", str(w / "ds" / "derived" / "pairs"),
                        "--queries", str(w / "queries.parquet"), "--methods", "source-panorama",
                        "--predictions", f"ground-truth={w / 'gt'}", "--objects", "diffuse-sphere",
                        "--width", "16", "--height", "12", "--samples", "1", "--no-spheres", "--no-physical",
                        "--workers", "1", "--out", str(w / "results")],
             lambda w: [w / "results"]),
)}


# ---------------------------------------------------------------- trials
@dataclass
class StageReport:
    """What a stage's trials found. `killed`: trials whose kill landed before the command ended;
    `identical`: reruns whose output tree hashed as the uninterrupted run's."""

    stage: str
    trials: int = 0
    killed: int = 0
    identical: int = 0
    reference_seconds: float = 0.0
    delays: list[float] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"stage": self.stage, "trials": self.trials, "killed": self.killed, "identical": self.identical,
                "reference_seconds": round(self.reference_seconds, 3),
                "delays": [round(d, 3) for d in self.delays], "failures": self.failures}


def _fresh_copy(inputs: Path, work: Path) -> None:
    if work.exists():
        shutil.rmtree(work)
    shutil.copytree(inputs, work, symlinks=True)


def _run_to_end(zygote: Zygote, argv: list[str], log: Path, cwd: Path) -> tuple[int, float]:
    t = time.perf_counter()
    zygote.start(argv, log, cwd)
    rc = zygote.wait()
    return rc, time.perf_counter() - t


def run_stage(zygote: Zygote, scenario: Scenario, folder: Path, *, trials: int = 10, seed: int = 0) -> StageReport:
    """`trials` kill-and-rerun trials of `scenario` under `folder` (inputs, work, logs)."""
    inputs, work = folder / "inputs", folder / "work"
    report = StageReport(scenario.name)
    scenario.prepare(inputs)
    argv, roots = scenario.argv(work), scenario.outputs(work)
    # two uninterrupted runs: the second is warm (what a trial's command is) and times the kill
    # window; both must hash the same, or no rerun could
    digests, seconds = [], []
    for attempt in range(2):
        _fresh_copy(inputs, work)
        log = folder / f"reference{attempt}.log"
        rc, took = _run_to_end(zygote, argv, log, folder)
        seconds.append(took)
        report.reference_seconds = min(seconds)  # the faster: more kills land before the end
        if rc != 0:
            report.failures.append(f"the uninterrupted run exited {rc}: {log.read_text()[-2000:]}")
            return report
        digests.append(tree_digest(roots, work))
    reference = digests[0]
    if digests[1] != reference:
        report.failures.append("two uninterrupted runs differ: " + "; ".join(tree_differences(*digests)[:8]))
        return report
    stage_index = list(SCENARIOS).index(scenario.name)
    for i in range(trials):
        rng = np.random.default_rng([seed, stage_index, i])
        delay = float(rng.uniform(0.0, 0.95 * report.reference_seconds))
        _fresh_copy(inputs, work)
        pid = zygote.start(argv, folder / f"trial{i:02d}-killed.log", folder)
        rc = zygote.wait(timeout=delay)
        if rc is None:
            zygote.kill(pid)
            rc = zygote.wait()
        report.trials += 1
        report.delays.append(delay)
        report.killed += rc == -signal.SIGKILL
        rc2, _ = _run_to_end(zygote, argv, folder / f"trial{i:02d}-rerun.log", folder)
        diffs = tree_differences(reference, tree_digest(roots, work)) if rc2 == 0 else []
        if rc2 == 0 and not diffs:
            report.identical += 1
        else:
            log = (folder / f"trial{i:02d}-rerun.log").read_text(errors="replace")[-1500:]
            report.failures.append(f"trial {i} (killed after {delay:.3f} s): rerun exited {rc2}; "
                                   + ("; ".join(diffs[:8]) if diffs else log))
    return report


def run_suite(stages: list[str], folder: Path, *, trials: int = 10, seed: int = 0) -> list[StageReport]:
    """Every stage's trials, one zygote for all."""
    with Zygote() as zygote:
        return [run_stage(zygote, SCENARIOS[s], folder / s, trials=trials, seed=seed) for s in stages]


def summary_line(reports: list[StageReport]) -> str:
    """`faults: synth 10/10 identical (10 killed), ...` for test output and the bench."""
    return "faults: " + ", ".join(f"{r.stage} {r.identical}/{r.trials} identical reruns ({r.killed} killed)"
                                  for r in reports)


# ---------------------------------------------------------------- the bench
def run(args) -> dict:
    """`cuboidmaps bench faults`: 20 trials per stage (10 with --quick), every stage."""
    trials = 10 if getattr(args, "quick", False) else 20
    t = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="cuboidmaps-faults-") as tmp:
        reports = run_suite(list(SCENARIOS), Path(tmp), trials=trials)
    rows = [{"stage": r.stage, "trials": r.trials, "killed": r.killed, "identical reruns": r.identical,
             "uninterrupted s": round(r.reference_seconds, 3)} for r in reports]
    return {"table": rows, "trials": sum(r.trials for r in reports),
            "identical_reruns": sum(r.identical for r in reports),
            "killed": sum(r.killed for r in reports), "seconds": round(time.perf_counter() - t, 1),
            "stages": [r.to_json() for r in reports], "summary": summary_line(reports)}


if __name__ == "__main__":  # pragma: no cover
    if sys.argv[1:] == ["zygote"]:
        _zygote_main()
    else:
        sys.exit("usage: python -m cuboidmaps.metrics.faults_bench zygote")
