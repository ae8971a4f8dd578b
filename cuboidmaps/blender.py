"""Running Blender (bpy) work in a fresh child process, and the scene set-up every job shares.

The driver never imports bpy (importing it rewrites sys.path and makes worker pools hang, and
Blender leaks memory across scenes). `run_job` starts `python -m cuboidmaps.blender_job`, which
imports the target "module:function", calls it with JSON keyword arguments and writes the JSON
result to a file; the child exits afterwards. Functions that run there may `import bpy` at
call time and use the helpers below (they import bpy lazily, so this module is safe to import
anywhere).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from . import blender_job
from . import conventions as cv
from .errors import CuboidmapsError


class BlenderJobError(CuboidmapsError):
    """A Blender child process failed (non-zero exit, crash, timeout)."""


def run_job(target: str, kwargs: dict, *, timeout: float | None = None, threads: int = 1,
            log_path: str | os.PathLike | None = None) -> dict:
    """Run `target` ("package.module:function") in a fresh Python process and return its
    JSON-able result. `threads` is exported as CUBOIDMAPS_THREADS for the job (Cycles' thread
    count). Raises BlenderJobError on failure: one line (the output's last line), the whole output in
    `log_path` or a temporary log file the message names."""
    with tempfile.TemporaryDirectory(prefix="cuboidmaps-job-") as tmp:
        args_p, res_p = Path(tmp) / "args.json", Path(tmp) / "result.json"
        args_p.write_text(json.dumps({"target": target, "kwargs": kwargs}), encoding="utf-8")
        env = dict(os.environ, CUBOIDMAPS_THREADS=str(threads), PYTHONHASHSEED="0",
                   CUBOIDMAPS_PARENT_PID=str(os.getpid()))
        # the errors catalogue's recorder (the test session) counts the child's raises too. A
        # recorder is installed only where the catalogue is loaded: looked up, not imported, so
        # that test tooling stays out of the generator's source identity (provenance follows imports)
        catalogue = sys.modules.get("cuboidmaps.errors_catalogue")
        sites_p = Path(tmp) / "errors-raised.json"
        env.pop(blender_job.CHILD_SITES_ENV, None)
        if catalogue is not None and catalogue.recording():
            env[blender_job.CHILD_SITES_ENV] = str(sites_p)
        cmd = [sys.executable, "-m", "cuboidmaps.blender_job", str(args_p), str(res_p)]
        log = open(log_path, "ab") if log_path else subprocess.PIPE
        try:
            proc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, timeout=timeout, env=env,
                                  cwd=tmp)
        except subprocess.TimeoutExpired:
            raise BlenderJobError(None, target, f"timed out after {timeout} s") from None
        finally:
            if log_path:
                log.close()
            if catalogue is not None and sites_p.is_file():
                catalogue.add_raised(json.loads(sites_p.read_text(encoding="utf-8")))
        out = proc.stdout.decode("utf-8", "replace") if proc.stdout else ""
        if proc.returncode == blender_job.FAILED and res_p.exists():
            err = json.loads(res_p.read_text(encoding="utf-8")).get(blender_job.ERROR_KEY, {})
            raise BlenderJobError(None, target, err.get("message", "failed"))
        if proc.returncode != 0 or not res_p.exists():
            # one line for the report (the output's last line, usually the exception), the whole
            # output kept in a log file beside it: a traceback never reaches the user's terminal
            lines = out.strip().splitlines()
            where = log_path
            if lines and not log_path:
                fd, where = tempfile.mkstemp(prefix="cuboidmaps-job-", suffix=".log")
                with os.fdopen(fd, "w", encoding="utf-8") as f:
                    f.write(out)
            last = f": {lines[-1].strip()}" if lines else ""
            raise BlenderJobError(None, target, f"exited with code {proc.returncode}{last}"
                                                + (f" (whole output: {where})" if where else ""))
        return json.loads(res_p.read_text(encoding="utf-8"))


# ---------------------------------------------------------------- helpers for inside a job
_SCRATCH: list[Path] = []


def scratch_file(name: str) -> Path:
    """A path for a file Blender writes and the job reads back at once (a render's multilayer
    EXR), in a folder private to this process under the system's temporary folder: never in an
    output tree, so a job killed mid-render leaves nothing there for a rerun to trip over (the
    fault suite found `.render-PID.exr` in an evaluation's renders). Removed when the process
    exits normally."""
    if not _SCRATCH:
        import atexit
        import shutil

        _SCRATCH.append(Path(tempfile.mkdtemp(prefix="cuboidmaps-scratch-")))
        atexit.register(shutil.rmtree, _SCRATCH[0], True)
    return _SCRATCH[0] / name


def job_threads() -> int:
    return max(1, int(os.environ.get("CUBOIDMAPS_THREADS", "1")))


def new_scene(width: int, height: int, *, samples: int, seed: int = 0, threads: int | None = None):
    """Empty factory scene set up for deterministic CPU Cycles: fixed seed and fixed thread
    count (renders are then bit-identical across runs and thread counts), denoising off, a
    black world.
    Returns the scene."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    sc.cycles.samples = int(samples)
    sc.cycles.seed = int(seed)
    sc.render.threads_mode = "FIXED"
    sc.render.threads = int(threads or job_threads())
    sc.render.resolution_x = int(width)
    sc.render.resolution_y = int(height)
    sc.render.resolution_percentage = 100
    # Denoising is on in a factory scene and smears light over the whole image (it changed a
    # marker test's centroids by pixels); off here, turned on by a job where a pass calls for it.
    sc.cycles.use_denoising = False
    world = bpy.data.worlds.new("world")
    sc.world = world
    set_world_color(world, (0.0, 0.0, 0.0))  # a new world glows 0.05 grey: nothing unasked-for
    return sc


def set_world_color(world, rgb, strength: float = 1.0) -> None:
    """Constant world background (linear RGB * strength) on the world's Background node."""
    bg = next(n for n in world.node_tree.nodes if n.bl_idname == "ShaderNodeBackground")
    bg.inputs["Color"].default_value = (float(rgb[0]), float(rgb[1]), float(rgb[2]), 1.0)
    bg.inputs["Strength"].default_value = float(strength)


def add_equirect_camera(scene, camera_to_world):
    """An equirect camera rendering exactly the panorama whose pose is `camera_to_world`
    (panorama frame of cuboidmaps.conventions)."""
    import bpy
    from mathutils import Matrix

    data = bpy.data.cameras.new("pano")
    data.type = "PANO"
    data.panorama_type = "EQUIRECTANGULAR"
    cam = bpy.data.objects.new("pano", data)
    scene.collection.objects.link(cam)
    m = cv.blender_camera_matrix_from_pose(camera_to_world)
    cam.matrix_world = Matrix(m.tolist())
    scene.camera = cam
    return cam


def set_multilayer_exr_output(scene, path: str | os.PathLike) -> None:
    """Float32 multi-part EXR output (Blender 5: media_type must be set before file_format)."""
    s = scene.render.image_settings
    s.media_type = "MULTI_LAYER_IMAGE"
    s.file_format = "OPEN_EXR_MULTILAYER"
    s.color_depth = "32"
    s.exr_codec = "ZIP"
    scene.render.filepath = str(path)


def empty_material(name: str):
    """A node material with no nodes (the default Principled BSDF removed), to build on."""
    import bpy

    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    for n in list(mat.node_tree.nodes):
        mat.node_tree.nodes.remove(n)
    return mat


def emission_material(name: str, rgb, strength: float = 1.0):
    """A material that only emits `rgb * strength` (linear), no reflection."""
    mat = empty_material(name)
    nt = mat.node_tree
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (float(rgb[0]), float(rgb[1]), float(rgb[2]), 1.0)
    em.inputs["Strength"].default_value = float(strength)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    return mat



