"""Cycles settings that follow from the scene: simulate only the effects a home calls for.

One table, `EFFECT_TABLE`, holds every effect: the Cycles keys it is made of, a test of whether a
scene needs it (`needs(facts) -> (bool, reason)`), the values the selection uses when it is
needed and when it is not, and the full-effects reference values. Everything else is derived
from it:
- `select(plan, samples, camera=k, resolution=w)`: the settings one panorama gets, with the
  reason for every choice and the calibration record (measured error against the reference and
  time saved, `CALIBRATION`), written to render.json;
- `reference(samples)`: every effect at its reference value (no denoiser, no adaptive stopping,
  unclamped, no guiding);
- `with_effect(settings, name)` / `without_effect(settings, name, like)`: one effect as in the
  reference / as in `like` (the bench's variants, `effect_variants`);
- `noise_samples(...)`: the per-panorama sample count from a pilot's measured variance.
Pure Python: the Blender job applies a settings dict with `apply` (the only function here that
touches bpy, and only the scene object it is handed).

The scene facts (`scene_facts`) are properties of the plan and of the camera's space:
- glossy lobes (glossy floors, thin-glass panes' mirror lobe) -> glossy bounces and reflective
  caustics (light off a glossy floor onto the walls: 4.4 % of the faces' ambient of a glossy home,
  `cuboidmaps bench synth`); a Diffuse BSDF has no glossy lobe, so 0 glossy bounces is exact;
- refractive materials -> transmission bounces and refractive caustics (the generator has none:
  panes are thin glass, straight transmission plus a mirror lobe);
- windows -> transparent bounces (panes and open frames are transparent surfaces; at most 2 on
  any path here, 4 allowed);
- volumes -> volume bounces (never);
- the camera's space's albedo (area-weighted, openings counting 0: `space_albedo`) and the
  passageways between it and the nearest lit space (a fixture or a window: the sky) -> diffuse
  bounce depth: the fewest bounces k >= DIFFUSE_BASE whose truncated series rho^(k+1) is under
  DIFFUSE_TAIL_BOUND, plus DIFFUSE_PER_HOP per passageway, capped at the reference's 16 (a
  bright room keeps light in longer paths: 8 bounces left a rho = 0.61 room 1.2-2.4 % dark;
  light from a neighbour arrives by longer paths: measured 6.5 % off with 8);
- a space with no fixture and no window (lit only through a passageway) -> path guiding, where
  the bench measured that it lowers the error per second (`GUIDING_WHERE_INDIRECT`);
- samples -> adaptive sampling (>= ADAPTIVE_FROM_SAMPLES) and the denoiser (below
  DENOISE_BELOW_SAMPLES, with or without a noise target; with one and under
  ACCURATE_PREFILTER_FROM_WIDTH wide at quality BALANCED with no prefilter, for 0.15
  CPU-s less per 128 x 64 render; from that width the ACCURATE prefilter, measured better per
  CPU-s there); emitters -> the light tree (only from
  LIGHT_TREE_MIN_LIGHTS at fixed samples: with a home's 13 it doubled the error and cost more;
  with a noise target the same count, LIGHT_TREE_NOISE_TARGET_MIN, outside spaces lit only
  through a passageway: on the demo homes' 19-33 emitters the labels' error per CPU-second was
  lower without it, `cuboidmaps bench synth-paired`).
Kept for every render: no glossy filter (blur_glossy 0: the filter raised the faces' ambient
error from 2.5 % to 4.2 % on 8 glossy-floor panoramas and saved no time, docs/synthetic.md);
the indirect clamp at twice the brightest fixture (bit-identical to unclamped on the bench's
homes); passes Combined, Depth and Object Index; the fixture pixels undenoised.
"""
from __future__ import annotations

import copy
import math
from collections import deque
from dataclasses import dataclass
from typing import Callable

from .plan import HDR_SCALE, LIGHT_STRENGTH, WALL_FACES, HomePlan

GLOSSY_BOUNCES = 2
TRANSMISSION_BOUNCES = 2
TRANSPARENT_BOUNCES = 4
VOLUME_BOUNCES = 2
#: Diffuse depth of a space with a fixture or a window: 4 left the faces' ambient 4.6 % dark
#: against 8 (bench synth, plain home, 256 x 128); 8 against 16 is 0.5 % in a room of albedo 0.60
#: (docs/synthetic.md), the least any room takes.
DIFFUSE_BASE = 8
#: A bright room keeps its light in longer paths: in a closed room of albedo rho the radiance
#: carried by paths of more than k diffuse bounces is rho^(k+1) of the total (the truncated
#: Neumann series). rho is `space_albedo`, openings counting 0. Measured (6 seeds a side, the
#: same seeds, 128 x 64, 16 spp, demo homes, docs/accuracy_time.md): 8 -> 16 bounces moved the
#: faces' ambient by +1.2..+2.4 % in home0002 r0 and r1 (rho 0.61, 0.59; rho^9 1.2 %, 0.8 %), by
#: +0.5..+0.8 % in home0000 r0 (0.53; 0.3 %), by at most 0.4 % in four rooms of 0.41..0.52, for
#: 4 % more CPU; 12 bounces gave 16's values within 0.1 %. The series understates the loss about
#: 1.7 times (light that leaves through an opening partly comes back from the neighbour), so the
#: depth is the fewest k >= DIFFUSE_BASE with rho^(k+1) <= DIFFUSE_TAIL_BOUND = 0.003 (about
#: 0.5 % measured): 11 at 0.61, 10 at 0.59, 9 at 0.53, 8 from 0.52 down.
DIFFUSE_TAIL_BOUND = 0.003
#: A space lit only through a passageway: its light arrives by longer paths. With 8 bounces its
#: labels were 6.5 % off, with 16 2.3 %, for 1.4 % more CPU (bench accuracy-time, knob
#: diffuse_bounces, 128 x 64, 16 spp): such spaces take the reference's 16.
DIFFUSE_PER_HOP = 8
REFERENCE_DIFFUSE = 16
DENOISE_BELOW_SAMPLES = 512
#: Renders with a noise target are denoised too: without it the thesis rule's face ambient (the
#: mean of the pixels under ambient_max) was further off, since the cut drops the bright half of
#: the noise (bench synth, demo home0002 pano01, 128 x 64: 40 spp undenoised 4.7 % against 16 spp
#: denoised 2.2 %; on one lit room, 16 spp undenoised was closer, 1.2 % against 1.4 %).
ADAPTIVE_FROM_SAMPLES = 16
ADAPTIVE_THRESHOLD = 0.01
#: The denoiser of a render with a noise target under ACCURATE_PREFILTER_FROM_WIDTH wide: OIDN at
#: quality BALANCED with no prefilter (the albedo and normal passes used as rendered).
#: HIGH with the ACCURATE prefilter (the fixed preset's) costs about 0.15 CPU-s per 128 x 64 render
#: whatever the samples (8 spp: 0.57 CPU-s against 0.42, tree on), a sixth of a 16-spp render, and
#: lowers the faces' ambient error no further (8 spp, 6 demo panoramas x 4 seeds, medians: 4.9 %
#: against 4.8 %, noise 3.1 % against 3.3 %; FAST quality 5.7 %; bench notes in docs/accuracy_time.md).
#: No prefilter rather than FAST: on these diffuse faces the albedo and normal passes are nearly
#: clean after a few samples, so filtering them buys nothing, and the labels came out closer (16 spp,
#: same seeds, tree off: `bench synth-paired` at 128 x 64, error^2 x CPU over the fixed preset's
#: 0.58 and 0.62 against FAST's 0.69 and 0.74 in two runs at the same CPU, error 1.06 against
#: 1.14 of the fixed preset's; on 12 demo panoramas x 10 seeds 1.08 against 1.16, lower on 7 of
#: 12; 2026-12-15, docs/accuracy_time.md, "Third pass").
#: From ACCURATE_PREFILTER_FROM_WIDTH wide the ACCURATE prefilter pays for itself (same seeds a
#: side, 16 spp, tree on, errors against 256-spp references): at 256 x 128, 1.9, 1.6, 1.1 % in
#: 3.0-3.7 CPU-s against FAST's 2.6, 1.8, 1.2 % in 2.7-3.2 (error^2 x CPU lower on 3 of 3 demo
#: panoramas; FAST's bias on small faces dominates once the noise is low); at 512 x 256, 1.6 and
#: 1.0 % against 2.0 and 1.0 % for 15 % more CPU (lower on 1, 9 % higher on the other). Quality
#: HIGH and BALANCED were bit-identical with the FAST prefilter (docs/accuracy_time.md). No
#: prefilter at 256 x 128 (synth-paired, 4 seeds, two runs): error^2 x CPU 0.68 and 0.77 against
#: ACCURATE's 0.72 and 0.68, error 1.07 against 0.97, 1.8 times ACCURATE's on one of the 4
#: panoramas: ACCURATE kept there.
NOISE_TARGET_DENOISER = {"denoising_quality": "BALANCED", "denoising_prefilter": "NONE"}
FIXED_DENOISER = {"denoising_quality": "HIGH", "denoising_prefilter": "ACCURATE"}
ACCURATE_PREFILTER_FROM_WIDTH = 256
#: The light tree is for many emitters. On a glossy glazed home with 13 (fixtures, windows' portals,
#: the sun) it doubled the labels' error and cost 28 % more CPU at 128 x 64 (16 spp: 1.4 % in
#: 1.04 CPU-s against 0.7 % in 0.81 without; 64 spp: 1.07 % against 0.48 %; bench accuracy-time,
#: knob light_tree; other widths not measured): the tree from 64 emitters, more than any home here.
LIGHT_TREE_MIN_LIGHTS = 64
#: With a noise target the labels' error per CPU-second decides. Measured first on the faces'
#: noise (the spread over 4 seeds, denoised: the tree ahead, 2.3 % in 0.78 CPU-s against 3.4 % in
#: 0.51), which leaves out what the denoiser takes from a noisier image; then on the error itself
#: (`cuboidmaps bench synth-paired`, 6 seeds a side, the same seeds): error^2 x CPU over the fixed
#: preset's, median over the 6 demo panoramas at 128 x 64, 0.74 with the tree off against 0.85
#: with it on (off lower on 3 of the 4 lit rooms, 1.6 times higher on home0000 pano00); at
#: 256 x 128 over the 4 lit panoramas 0.69 against 0.79 (ACCURATE prefilter both; 2026-12-15
#: 11:20 run, docs/accuracy_time.md). So with a
#: noise target the tree follows the same rule as at fixed samples (from 64 emitters), and is off
#: in a space lit only through a passageway whatever the count (home0001 pano00: 3.9 % without
#: against 7.4 % with, at 16 spp: the tree picks lights behind walls). Scored instead by the CPU
#: at which the labels reach the fixed preset's error (synth-paired's time_at_fixed_error, 16 seeds
#: on 8 demo panoramas: docs/accuracy_time.md, "Fourth pass") the tree on was ahead, 0.70 against
#: 1.11 on the median, since the tree lowers the denoiser's bias; but with the noise target's
#: pilots, which measure the undenoised noise, it over-sampled: bench synth 0.83 of the fixed
#: preset's CPU at 1.05 of its error, homes 3-5 1.02 at 0.89, against 0.60 / 1.18 and 0.65 / 0.95
#: without it (whole samples both). So the rule stays.
LIGHT_TREE_NOISE_TARGET_MIN = LIGHT_TREE_MIN_LIGHTS
#: Path guiding in spaces lit only through a passageway, if it lowered the error per second. It did
#: not: at 16 spp 9.9 % in 1.14 CPU-s against 4.1 % in 0.92 without, at 64 spp 5.0 % against 2.0 %
#: (bench accuracy-time, knob path_guiding, 128 x 64; the same in a lit room). Deterministic
#: (use_deterministic_guiding: same seed, same pixels, checked by the bench). Off.
GUIDING_WHERE_INDIRECT = False
GUIDING_TRAINING_SAMPLES = 16
CLAMP_INDIRECT = 2.0 * LIGHT_STRENGTH[1] / HDR_SCALE
#: The noise target: relative RMS error over the faces' ambient and the lights' strengths.
NOISE_TARGET = 0.01
PILOT_SAMPLES = 2
#: The pilots render at 1 / PILOT_DOWNSCALE of the width and height: a face's noise scales
#: with 1 / sqrt(pixels x samples), so a quarter of the pixels measures it at a quarter of the cost.
PILOT_DOWNSCALE = 2
MIN_SAMPLES = 4
#: An allowance for what an error target holds beside the noise. Against the error with the
#: reference, the selection's noise seemed under-predicted (bench synth's selected section, 6 demo
#: panoramas x 6 renders, tree off: measured over predicted 1.78, 1.19, 1.10, 0.97, 0.68, 1.97;
#: the median, 1.15, scales the pilots' error before the samples are chosen). Measured apart
#: (docs/accuracy_time.md, "Third pass": 12 panoramas, 20 seeds, 8 pilot pairs each), the pilots
#: over-predict the noise itself a little (1.14 on the median; `bench synth-paired`'s section
#: `pilots` 0.98 against 6 seeds); the rest of that error is the denoiser's bias, which the
#: factor stands in for where the target is an error against a reference.
PILOT_NOISE_FACTOR = 1.15


# ---------------------------------------------------------------- scene facts
def passage_hops(plan: HomePlan) -> dict[str, int]:
    """{space id: passageways between it and the nearest space with a fixture or a window}
    (breadth-first over the passageways; a space with its own light is 0). A space no light
    reaches (none in the generator) is absent."""
    lit = {li.space for li in plan.lights} | {w.spaces[0] for w in plan.windows}
    nbrs: dict[str, set] = {s.id: set() for s in plan.spaces}
    for p in plan.passageways:
        a, b = p.spaces
        nbrs[a].add(b)
        nbrs[b].add(a)
    hops = {s: 0 for s in lit if s in nbrs}
    todo = deque(hops)
    while todo:
        s = todo.popleft()
        for n in sorted(nbrs[s]):
            if n not in hops:
                hops[n] = hops[s] + 1
                todo.append(n)
    return hops


def space_albedo(plan: HomePlan, space_id: str) -> float:
    """Area-weighted mean albedo (channel mean) of a space's floor, ceiling and walls, its
    passageways and windows counting 0 (light leaves through them): what the diffuse depth
    reads. Walls are the outline's perimeter x the height; emissive and transparent materials
    count 0; furniture is left out. A number in [0, 1], rounded to 3 decimals."""
    s = plan.space(space_id)

    def albedo(key: str) -> float:
        m = plan.materials.get(key)
        return float(sum(m.albedo) / 3.0) if m is not None and m.kind in ("diffuse", "glossy") else 0.0

    poly = s.polygon()
    perimeter = sum(math.dist(poly[i], poly[(i + 1) % len(poly)]) for i in range(len(poly)))
    floor, walls = s.area, perimeter * s.height
    holes = sum((o.hi - o.lo) * (o.top - o.bottom) for o in plan.passageways + plan.windows if space_id in o.spaces)
    wall_albedo = sum(albedo(f"{space_id}/{f}") for f in WALL_FACES) / len(WALL_FACES)
    total = 2.0 * floor + walls
    lit = floor * (albedo(f"{space_id}/floor") + albedo(f"{space_id}/ceiling")) + max(walls - holes, 0.0) * wall_albedo
    return round(lit / total, 3) if total > 0 else 0.0


def tail_depth(rho: float, bound: float = DIFFUSE_TAIL_BOUND) -> int:
    """The fewest diffuse bounces k >= DIFFUSE_BASE with rho^(k+1) <= bound (at most
    REFERENCE_DIFFUSE): the depth whose truncated series leaves under `bound` of a closed room's
    radiance out."""
    if not 0.0 < rho < 1.0:
        return DIFFUSE_BASE if rho <= 0.0 else REFERENCE_DIFFUSE
    k = math.ceil(math.log(bound) / math.log(rho) - 1.0 - 1e-9)
    return int(min(max(k, DIFFUSE_BASE), REFERENCE_DIFFUSE))


def scene_facts(plan: HomePlan, camera: int | None = None, resolution: int | None = None,
                samples: int = 16, noise_target: float | None = None) -> dict:
    """What the effect tests read: material kinds, windows, emitters, and for the camera's space
    (camera index `camera`; None = the worst camera of the home) the passageways to the nearest
    light, its own fixtures and windows (None: the fewest over the cameras' spaces) and whether
    it is lit only indirectly. JSON-able."""
    kinds = sorted({m.kind for m in plan.materials.values()})
    hops = passage_hops(plan)
    spaces = [plan.cameras[camera].space] if camera is not None else sorted({c.space for c in plan.cameras})
    far = max((hops.get(s, REFERENCE_DIFFUSE) for s in spaces), default=0)
    direct = {li.space for li in plan.lights} | {w.spaces[0] for w in plan.windows}
    albedo = max(space_albedo(plan, s) for s in spaces) if spaces else 0.0
    fixtures = min((sum(li.space == s for li in plan.lights) for s in spaces), default=0)
    windows = min((sum(w.spaces[0] == s for w in plan.windows) for s in spaces), default=0)
    return {"material_kinds": kinds, "glossy_lobe": [k for k in kinds if k in ("glossy", "thin_glass")],
            "refractive": plan.has_refractive, "windows": len(plan.windows), "volumes": 0,
            "emitters": len(plan.lights) + len(plan.windows) + (1 if plan.sky.sun_irradiance > 0 else 0),
            "camera_space": spaces[0] if camera is not None else None, "passageways_to_light": int(far),
            "space_albedo": albedo, "space_fixtures": int(fixtures), "space_windows": int(windows),
            "lit_only_indirectly": any(s not in direct for s in spaces),
            "resolution": resolution, "samples": int(samples), "noise_target": noise_target}


# ---------------------------------------------------------------- the table
@dataclass(frozen=True)
class Effect:
    """One row of the selection: `keys` are its Cycles properties (`section` "cycles") or its
    scene switches (`section` "scene": what `apply` does to the scene's objects); `needs(facts)`
    says whether a scene calls for it and why; `on(facts)` / `off` are the values the selection
    uses when it does / does not; `reference` the full-effects values. `kind`: "effect" (dropped
    where absent), "approximation" (kept by every render, measured against the reference) or
    "sampler" (how the samples are spent: no bias, only noise and time)."""

    name: str
    keys: tuple[str, ...]
    needs: Callable[[dict], tuple[bool, str]]
    on: Callable[[dict], dict]
    off: dict
    reference: dict
    kind: str = "effect"
    section: str = "cycles"


def _diffuse_depth(f: dict) -> dict:
    return {"diffuse_bounces": min(REFERENCE_DIFFUSE,
                                   tail_depth(f["space_albedo"]) + DIFFUSE_PER_HOP * f["passageways_to_light"])}


def _adaptive(f: dict) -> dict:
    return {"use_adaptive_sampling": True, "adaptive_threshold": ADAPTIVE_THRESHOLD,
            "adaptive_min_samples": 0}


def _denoise_needed(f: dict) -> tuple[bool, str]:
    if f["samples"] >= DENOISE_BELOW_SAMPLES:
        return False, f"samples {f['samples']} >= {DENOISE_BELOW_SAMPLES}: noise-free enough"
    why = (f"samples {f['samples']} < {DENOISE_BELOW_SAMPLES}: denoised (the thesis rule's face ambient "
           f"cuts noisy pixels at ambient_max; undenoised it was further off, bench synth)")
    if f.get("noise_target") is not None:
        if _light_prefilter(f):
            why += (f"; {f['resolution']} wide (< {ACCURATE_PREFILTER_FROM_WIDTH}): quality BALANCED, no "
                    f"prefilter (HIGH / ACCURATE cost 0.15 CPU-s more at 128 x 64 for no lower error; FAST "
                    f"was further off, bench synth-paired)")
        else:
            why += (f"; {f['resolution'] or 'unknown'} wide: quality HIGH, prefilter ACCURATE (from "
                    f"{ACCURATE_PREFILTER_FROM_WIDTH} wide its lower bias on small faces outweighs its cost)")
    return True, why


def _light_prefilter(f: dict) -> bool:
    """With a noise target, NOISE_TARGET_DENOISER (no prefilter) below
    ACCURATE_PREFILTER_FROM_WIDTH wide (a known width only); the ACCURATE prefilter at and above it."""
    return f.get("resolution") is not None and int(f["resolution"]) < ACCURATE_PREFILTER_FROM_WIDTH


def _denoiser_on(f: dict) -> dict:
    light = f.get("noise_target") is not None and _light_prefilter(f)
    return {"use_denoising": True, **(NOISE_TARGET_DENOISER if light else FIXED_DENOISER)}


def _light_tree_needed(f: dict) -> tuple[bool, str]:
    if f.get("noise_target") is None:
        return f["emitters"] >= LIGHT_TREE_MIN_LIGHTS, f"{f['emitters']} emitters (tree from {LIGHT_TREE_MIN_LIGHTS})"
    if f["lit_only_indirectly"]:
        return False, "noise target, a space lit only through a passageway: the tree picks lights behind walls"
    return (f["emitters"] >= LIGHT_TREE_NOISE_TARGET_MIN,
            f"noise target: {f['emitters']} emitters (tree from {LIGHT_TREE_NOISE_TARGET_MIN}: below that the "
            f"labels' error per CPU-s was lower without it, bench synth-paired)")


def _portals_needed(f: dict) -> tuple[bool, str]:
    if f.get("noise_target") is None:
        return True, "a portal at every window (the fixed samples' renders were not measured without them)"
    if f["space_windows"] and not f["space_fixtures"]:
        return True, (f"noise target, the space's own light is daylight through its {f['space_windows']} "
                      f"window(s): their portals guide the sky's samples")
    return False, (f"noise target, the space has {f['space_fixtures']} fixture(s) and {f['space_windows']} "
                   f"window(s): without the portals the faces' error was 0.96 of the fixed preset's against "
                   f"1.22 with them, for about a fifth less CPU (8 demo panoramas; docs/accuracy_time.md, "
                   f"fifth pass)")


def _const(d: dict) -> Callable[[dict], dict]:
    return lambda f: dict(d)


EFFECT_TABLE: tuple[Effect, ...] = (
    Effect("glossy", ("glossy_bounces",),
           lambda f: (bool(f["glossy_lobe"]), f"glossy lobes: {', '.join(f['glossy_lobe'])}") if f["glossy_lobe"]
           else (False, "no material has a glossy lobe"),
           _const({"glossy_bounces": GLOSSY_BOUNCES}), {"glossy_bounces": 0}, {"glossy_bounces": 8}),
    Effect("reflective_caustics", ("caustics_reflective",),
           lambda f: (True, "glossy lobes reflect light onto diffuse faces (4.4 % of a glossy home's ambient)")
           if f["glossy_lobe"] else (False, "no glossy lobe: no reflective caustic path exists"),
           _const({"caustics_reflective": True}), {"caustics_reflective": False}, {"caustics_reflective": True}),
    Effect("transmission", ("transmission_bounces",),
           lambda f: (True, "refractive material") if f["refractive"]
           else (False, "no refractive material (panes are thin glass)"),
           _const({"transmission_bounces": TRANSMISSION_BOUNCES}), {"transmission_bounces": 0},
           {"transmission_bounces": 8}),
    Effect("refractive_caustics", ("caustics_refractive",),
           lambda f: (True, "refractive material") if f["refractive"] else (False, "no refractive material"),
           _const({"caustics_refractive": True}), {"caustics_refractive": False}, {"caustics_refractive": True}),
    Effect("transparent", ("transparent_max_bounces",),
           lambda f: (True, f"{f['windows']} window pane(s)") if f["windows"] else (False, "no windows"),
           _const({"transparent_max_bounces": TRANSPARENT_BOUNCES}), {"transparent_max_bounces": 0},
           {"transparent_max_bounces": 16}),
    Effect("volume", ("volume_bounces",),
           lambda f: (True, "volumes present") if f["volumes"] else (False, "no volumes"),
           _const({"volume_bounces": VOLUME_BOUNCES}), {"volume_bounces": 0}, {"volume_bounces": 2}),
    Effect("deep_diffuse", ("diffuse_bounces",),
           lambda f: (True, f"albedo {f['space_albedo']:.3f} (rho^(k+1) <= {DIFFUSE_TAIL_BOUND}: "
                            f"{tail_depth(f['space_albedo'])}) and {f['passageways_to_light']} passageway(s) to "
                            f"the nearest light: {_diffuse_depth(f)['diffuse_bounces']} = "
                            f"{tail_depth(f['space_albedo'])} + {DIFFUSE_PER_HOP} per passageway "
                            f"(reference {REFERENCE_DIFFUSE})"),
           _diffuse_depth, {"diffuse_bounces": DIFFUSE_BASE}, {"diffuse_bounces": REFERENCE_DIFFUSE},
           kind="approximation"),
    Effect("unclamped", ("sample_clamp_indirect",),
           lambda f: (True, "indirect clamp at twice the brightest fixture: clamps fireflies only"),
           _const({"sample_clamp_indirect": CLAMP_INDIRECT}), {"sample_clamp_indirect": CLAMP_INDIRECT},
           {"sample_clamp_indirect": 0.0}, kind="approximation"),
    Effect("denoiser", ("use_denoising", "denoising_quality", "denoising_prefilter"), _denoise_needed,
           _denoiser_on, {"use_denoising": False, **FIXED_DENOISER}, {"use_denoising": False, **FIXED_DENOISER},
           kind="sampler"),
    Effect("adaptive", ("use_adaptive_sampling", "adaptive_threshold", "adaptive_min_samples"),
           lambda f: (f["samples"] >= ADAPTIVE_FROM_SAMPLES,
                      f"samples {f['samples']} ({'>=' if f['samples'] >= ADAPTIVE_FROM_SAMPLES else '<'} "
                      f"{ADAPTIVE_FROM_SAMPLES}: adaptive stopping from {ADAPTIVE_FROM_SAMPLES})"),
           _adaptive, {"use_adaptive_sampling": False, "adaptive_threshold": ADAPTIVE_THRESHOLD,
                       "adaptive_min_samples": 0},
           {"use_adaptive_sampling": False, "adaptive_threshold": ADAPTIVE_THRESHOLD, "adaptive_min_samples": 0},
           kind="sampler"),
    Effect("light_tree", ("use_light_tree",), _light_tree_needed,
           _const({"use_light_tree": True}), {"use_light_tree": False}, {"use_light_tree": True}, kind="sampler"),
    Effect("window_portals", ("window_portals",), _portals_needed, _const({"window_portals": True}),
           {"window_portals": False}, {"window_portals": True}, kind="sampler", section="scene"),
    Effect("path_guiding", ("use_guiding", "use_surface_guiding", "use_deterministic_guiding",
                            "guiding_training_samples"),
           lambda f: (GUIDING_WHERE_INDIRECT and f["lit_only_indirectly"],
                      ("lit only through a passageway" if f["lit_only_indirectly"] else "a fixture or window in the space")
                      + ("" if GUIDING_WHERE_INDIRECT else "; guiding off: it did not lower the error per second "
                                                           "(bench accuracy-time)")),
           _const({"use_guiding": True, "use_surface_guiding": True, "use_deterministic_guiding": True,
                   "guiding_training_samples": GUIDING_TRAINING_SAMPLES}),
           {"use_guiding": False, "use_surface_guiding": True, "use_deterministic_guiding": True,
            "guiding_training_samples": GUIDING_TRAINING_SAMPLES},
           {"use_guiding": False, "use_surface_guiding": True, "use_deterministic_guiding": True,
            "guiding_training_samples": GUIDING_TRAINING_SAMPLES}, kind="sampler"),
)
EFFECTS_BY_NAME = {e.name: e for e in EFFECT_TABLE}
#: The Cycles properties each effect is made of (derived from the table).
EFFECT_KEYS = {e.name: e.keys for e in EFFECT_TABLE}
#: What `with_effect` accepts: an effect of the table, or "denoising_off".
EFFECTS = (*EFFECT_KEYS, "denoising_off")
#: Settings no row varies: the same in the selection and the reference. The sampling pattern is
#: the factory scene's, stated so that every render.json records it and a bench variant that
#: changes it cannot leak into the next render of a reused scene. Cycles' blue-noise pattern
#: spreads a pixel's error as blue noise, which a face's mean over hundreds of pixels could have
#: gained from; at 16 spp the faces' noise came out the same (blue noise over tabulated Sobol
#: 0.90-1.09 per panorama, 0.99 on the median of 8; the error 0.95) for 9 % more CPU, error^2 x
#: CPU 0.94 of the fixed preset's against the selection's 0.92 (`bench synth-paired --seeds 16
#: --homes 4`'s `blue_noise`; docs/accuracy_time.md, fifth pass).
SAMPLING_PATTERN = "TABULATED_SOBOL"
#: The name prefix of the windows' portal lights (`render_job.build_scene`), which the
#: "window_portals" row switches.
PORTAL_PREFIX = "portal_"
FIXED_CYCLES = {"denoiser": "OPENIMAGEDENOISE", "denoising_input_passes": "RGB_ALBEDO_NORMAL", "blur_glossy": 0.0,
                "sample_clamp_direct": 0.0, "sampling_pattern": SAMPLING_PATTERN}
VIEW_LAYER = {"use_pass_combined": True, "use_pass_z": True, "use_pass_object_index": True,
              "pass_alpha_threshold": 0.0}

#: What `cuboidmaps bench synth` / `bench accuracy-time` measured for each row, copied into every
#: render.json beside the choice (the run, its settings and the machine's load are in
#: docs/accuracy_time.md and docs/synthetic.md): bias of the selection's value against the
#: reference's (faces' ambient, relative) and the render time it saves (fraction of the render).
CALIBRATION = {
    "source": "cuboidmaps bench synth (effects: 128 x 64, 256-spp references, docs/synthetic.md) and "
              "cuboidmaps bench accuracy-time (docs/accuracy_time.md)",
    "effects": {
        "glossy": {"face_ambient_bias_when_off": 0.0, "time_saved_fraction": 0.0,
                   "note": "bit-identical without glossy lobes; 5.7 % bias if dropped in a glossy home"},
        "reflective_caustics": {"face_ambient_bias_when_off": 0.0, "time_saved_fraction": 0.0,
                                "note": "bit-identical without glossy lobes; 4.4 % if dropped in a glossy home"},
        "transmission": {"face_ambient_bias_when_off": 0.0, "time_saved_fraction": 0.0, "note": "bit-identical"},
        "refractive_caustics": {"face_ambient_bias_when_off": 0.0, "time_saved_fraction": 0.0,
                                "note": "bit-identical"},
        "transparent": {"face_ambient_bias_when_off": 0.0, "time_saved_fraction": 0.0,
                        "note": "bit-identical without windows"},
        "volume": {"face_ambient_bias_when_off": 0.0, "time_saved_fraction": 0.0, "note": "bit-identical"},
        "deep_diffuse": {"face_ambient_bias": 0.005, "time_saved_fraction": 0.04,
                         "note": "depth from the room's albedo (rho^(k+1) <= 0.003, openings counting 0): 8 "
                                 "against 16 bounces was 0.5..0.8 % at albedo 0.53 and 1.2..2.4 % at 0.59..0.61 "
                                 "(the rule takes 9 and 10..11; 12 gave 16's values within 0.1 %); 16 costs 4 % "
                                 "more CPU than 8 (docs/accuracy_time.md)"},
        "unclamped": {"face_ambient_bias": 0.0, "time_saved_fraction": 0.0, "note": "bit-identical"},
    },
    #: bench synth, section "selected" (6 demo panoramas, 128 x 64, 2026-12-15 12:55 UTC, 12
    #: renders a side): the selection's labels' bias against the full-effects reference (median;
    #: paired_bias of two seed-sharing pairs), its CPU time with the fixed preset's error as its
    #: noise target over the fixed preset's (median), and its error over the fixed preset's
    #: (median). held_out: the same on demo homes 3-5 (docs/accuracy_time.md).
    "selection": {"label_error_vs_reference": 0.0007, "time_fraction_at_the_fixed_error_as_target": 0.63,
                  "error_over_fixed": 1.12, "held_out": {"time_fraction": 0.66, "error_over_fixed": 0.93},
                  "source": "cuboidmaps bench synth (selected), docs/accuracy_time.md"},
}


def _row_values(effect: Effect, facts: dict) -> tuple[dict, bool, str]:
    needed, why = effect.needs(facts)
    return (effect.on(facts) if needed else dict(effect.off)), bool(needed), why


def _max_bounces(c: dict) -> None:
    c["max_bounces"] = c["diffuse_bounces"] + c["glossy_bounces"] + c["transmission_bounces"]


def select(plan: HomePlan, samples: int, *, camera: int | None = None, resolution: int | None = None,
           noise_target: float | None = None) -> dict:
    """Settings for panorama `camera` of `plan` (None: every panorama of the home, at its
    deepest space) at `samples` samples per pixel and width `resolution` (None: not known);
    `noise_target`: the samples were chosen by the pilots for that target (kept in "facts").

    Returns {"cycles": {property: value} for scene.cycles, "view_layer": {property: value},
    "scene": {switch: value} (`apply`: "window_portals", whether the windows' portal lights are in
    the render), "passes": {pass: how it is sampled}, "reasons": {effect: why}, "effects_off": [names],
    "approximations": [names], "facts": scene_facts, "calibration": {effect: measured bias and
    time saved}}.
    """
    if int(samples) < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    facts = scene_facts(plan, camera, resolution, int(samples), noise_target)
    cyc = {"samples": int(samples), **FIXED_CYCLES}
    scn: dict = {}
    reasons, off, approx, on = {}, [], [], {}
    for e in EFFECT_TABLE:
        vals, needed, why = _row_values(e, facts)
        (scn if e.section == "scene" else cyc).update(vals)
        reasons[e.name] = why
        on[e.name] = needed
        if e.kind == "effect" and not needed:
            off.append(e.name)
        elif e.kind == "approximation" and vals != e.reference:
            approx.append(e.name)
    _max_bounces(cyc)
    reasons["blur_glossy"] = "no filtering: it raised the faces' ambient error at 16 spp (docs/synthetic.md)"
    cal = CALIBRATION["effects"]
    calibration = {"source": CALIBRATION["source"], "selection": dict(CALIBRATION["selection"]),
                   **{n: cal[n] for n in off + approx if n in cal}}
    denoise = cyc["use_denoising"]
    return {
        "cycles": cyc,
        "view_layer": dict(VIEW_LAYER),
        "scene": scn,
        "passes": {
            "Combined": {"adaptive_sampling": cyc["use_adaptive_sampling"], "denoised": denoise,
                         **({"fixture_pixels": "undenoised (emission has no sampling noise)"} if denoise else {})},
            "Depth": {"source": "first sample of each pixel", "adaptive_sampling": False, "denoised": False},
            "IndexOB": {"source": "first sample of each pixel", "adaptive_sampling": False, "denoised": False},
        },
        "reasons": reasons,
        "effects_off": off,
        "approximations": approx,
        "facts": facts,
        "calibration": calibration,
    }


def reference(samples: int) -> dict:
    """Every row at its reference value: full effects, unclamped, no denoising, no adaptive
    stopping, no guiding, the light tree on: the bench's reference."""
    cyc = {"samples": int(samples), **FIXED_CYCLES}
    scn: dict = {}
    for e in EFFECT_TABLE:
        (scn if e.section == "scene" else cyc).update(e.reference)
    cyc["max_bounces"] = 32
    return {"cycles": cyc, "view_layer": dict(VIEW_LAYER), "scene": scn, "passes": {},
            "reasons": {"all": "reference: every effect on"}, "effects_off": [], "approximations": []}


def _copy_effect(settings: dict, effect: str, source: dict) -> dict:
    section = EFFECTS_BY_NAME[effect].section
    src = source.get(section, {})
    vals = {k: src[k] for k in EFFECT_KEYS[effect] if k in src}
    if section == "cycles":
        return with_cycles(settings, **vals)
    s = copy.deepcopy(settings)
    s.setdefault(section, {}).update(vals)
    return s


def with_cycles(settings: dict, **cycles) -> dict:
    """A copy of `settings` with some Cycles properties set (max_bounces recomputed): the
    benches' one-knob variants of a selection."""
    s = copy.deepcopy(settings)
    s["cycles"].update(cycles)
    _max_bounces(s["cycles"])
    return s


def with_effect(settings: dict, effect: str) -> dict:
    """A copy of `settings` with one row of EFFECT_TABLE set as in the reference;
    "denoising_off" turns the denoiser off instead (to measure what denoising buys)."""
    if effect not in EFFECTS:
        raise ValueError(f"unknown effect {effect!r}; expected one of {EFFECTS}")
    if effect == "denoising_off":
        s = copy.deepcopy(settings)
        s["cycles"]["use_denoising"] = False
        return s
    return _copy_effect(settings, effect, reference(settings["cycles"]["samples"]))


def without_effect(settings: dict, effect: str, like: dict) -> dict:
    """A copy of `settings` (e.g. the reference) with one effect set as in `like` (e.g. the
    selection): the reference minus one effect, to measure that effect's bias alone."""
    if effect not in EFFECT_KEYS:
        raise ValueError(f"unknown effect {effect!r}; expected one of {tuple(EFFECT_KEYS)}")
    return _copy_effect(settings, effect, like)


def effect_variants(selected: dict, samples_high: int) -> list[dict]:
    """The bench's variants, from the table: for every effect the selection turned off and every
    approximation it keeps, the reference with only that row as selected ("off_<name>"); for
    every effect it keeps on, the reference with that row at its off value ("dropped_<name>").
    Each {"name", "effect", "settings"}; all at `samples_high`, unclamped rows as the reference."""
    ref = reference(samples_high)
    out = []
    for e in EFFECT_TABLE:
        if e.kind == "sampler":
            continue
        if e.name in selected["effects_off"] or e.name in selected["approximations"]:
            out.append({"name": f"off_{e.name}", "effect": e.name,
                        "settings": without_effect(ref, e.name, selected)})
        elif e.kind == "effect":
            out.append({"name": f"dropped_{e.name}", "effect": e.name,
                        "settings": without_effect(ref, e.name, {"cycles": dict(e.off)})})
    return out


# ---------------------------------------------------------------- the noise target
def label_error(values: dict, ref: dict, min_value: float = 1e-6) -> float | None:
    """Relative RMS error of `values` against `ref` ({key: float}; keys "f<id>" faces' ambient,
    "l<id>" fixtures' strengths), per group (the key's first letter), the larger group's, so
    that the nearly noise-free fixtures do not dilute the faces: what the noise target bounds,
    measured against a reference."""
    return group_rms({k: (values[k] - ref[k]) / ref[k] for k in ref if k in values and ref[k] > min_value})


def paired_bias(values1: dict, ref1: dict, values2: dict, ref2: dict, min_value: float = 1e-6) -> float | None:
    """The RMS bias of a configuration against the reference, from two pairs of renders, each
    pair sharing a seed ((values1, ref1) and (values2, ref2), label values as in label_error):
    with d_j = (values_j - ref_j) / ref_j per key, E[d1 d2] = bias^2 when the two pairs' noise is
    independent, whatever the pairs share within (common random numbers cancel in each d, which
    a noise floor subtracted afterwards would over-correct). Per group (faces, fixtures) the mean
    of d1 d2, the larger group's, square-rooted (0 where noise leaves it negative). None
    without keys."""
    groups: dict[str, list] = {}
    for k in ref1:
        if k in ref2 and k in values1 and k in values2 and ref1[k] > min_value and ref2[k] > min_value:
            groups.setdefault(k[0], []).append((values1[k] - ref1[k]) / ref1[k] * (values2[k] - ref2[k]) / ref2[k])
    if not groups:
        return None
    return math.sqrt(max(max(sum(v) / len(v) for v in groups.values()), 0.0))


def group_rms(relative: dict) -> float | None:
    """The RMS of relative errors {key: float} per group (the key's first letter: "f" faces'
    ambient, "l" fixtures' strengths), the larger group's; None without keys. Shared by
    label_error (against a reference) and render_job.pilot_noise (the pilots' own noise)."""
    groups: dict[str, list] = {}
    for k, v in relative.items():
        groups.setdefault(k[0], []).append(v * v)
    return max(math.sqrt(sum(v) / len(v)) for v in groups.values()) if groups else None


def noise_samples(pilot_error: float | None, pilot_samples: int, target: float = NOISE_TARGET, *,
                  pixel_fraction: float = 1.0, lo: int = MIN_SAMPLES, hi: int = 1024) -> int:
    """Samples per pixel that bring a relative error measured by pilots of `pilot_samples`
    (both together) at `pixel_fraction` of the final's pixels to `target`. A face's mean
    averages independent pixels, so its noise falls as 1 / sqrt(pixels x samples):
    n = pilot_samples * pixel_fraction * (pilot_error / target)^2, rounded up to a whole
    sample (a multiple of 4 until 2026-12-15, which overshot by 2 samples on the average, a
    tenth of a 20-spp render) and kept in [lo, hi]. No measurement (None): `hi`."""
    if not target > 0:
        raise ValueError(f"noise target must be > 0, got {target}")
    if pilot_error is None:
        return int(hi)
    n = math.ceil(pilot_samples * pixel_fraction * (pilot_error / target) ** 2 - 1e-9)
    return int(min(max(n, lo), hi))


def predicted_error(pilot_error: float | None, pilot_samples: int, samples: int, pixel_fraction: float = 1.0):
    """The relative error `noise_samples`' model expects at `samples` (None without a pilot)."""
    if pilot_error is None:
        return None
    return pilot_error * math.sqrt(pilot_samples * pixel_fraction / samples)


def pilot_settings(settings: dict, samples: int = PILOT_SAMPLES) -> dict:
    """The pilot render: `settings` at `samples`, undenoised and non-adaptive (the variance the
    target is about is the sampler's; the denoiser only hides it per pixel)."""
    s = copy.deepcopy(settings)
    s["cycles"].update(samples=int(samples), use_denoising=False, use_adaptive_sampling=False)
    return s


def apply(scene, settings: dict) -> None:
    """Set `settings` (from `select` / `reference`) on a bpy scene and its first view layer, and
    its "scene" switches on the scene's objects (window_portals: the lights named PORTAL_PREFIX...
    in the render or not)."""
    for k, v in settings["cycles"].items():
        setattr(scene.cycles, k, v)
    vl = scene.view_layers[0]
    for k, v in settings["view_layer"].items():
        setattr(vl, k, v)
    portals = settings.get("scene", {}).get("window_portals")
    if portals is not None:
        for ob in scene.objects:
            if ob.type == "LIGHT" and ob.name.startswith(PORTAL_PREFIX):
                ob.hide_render = not portals
