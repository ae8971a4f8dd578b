"""The command line: help, usage errors (exit 2), benchmarks registry, io bench smoke."""
import json
import subprocess
import sys

from cuboidmaps.cli import main


def test_help_and_unknown_command(capsys):
    assert main(["--help"]) == 0
    assert "validate" in capsys.readouterr().out
    assert main(["no-such-command"]) == 2


def test_bench_unknown_name_suggests(capsys):
    assert main(["bench", "iox"]) == 2
    assert "did you mean 'io'" in capsys.readouterr().err


def test_bench_io_quick_json():
    r = subprocess.run([sys.executable, "-m", "cuboidmaps", "bench", "io", "--json", "--quick"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for k in ("exr_read_overhead", "crop_speedup_vs_py360convert", "crop_max_abs_diff"):
        assert isinstance(out[k], float) and out[k] > 0
    # correctness is checked here; the speed figures are for the bench's own table
    assert out["crop_max_abs_diff"] <= 1e-3
