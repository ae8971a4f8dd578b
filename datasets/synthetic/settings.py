"""Cycles settings that follow from the scene: simulate only the effects a home calls for.

`select(plan, samples)` returns the settings one render gets and, for every choice, the reason
(recorded per panorama in render.json). `reference(samples)` is the full-effects configuration
the bench compares against; `with_effect(settings, name)` turns one effect back on and
`without_effect(reference, name, selected)` takes one out of the reference. Pure
Python: the Blender job applies the dict with `apply` (the only function here that touches bpy,
and only the scene object it is handed).

Rules (each a property of the plan, not of the panorama):
- glossy bounces only if some material has a glossy lobe (glossy floors, thin-glass panes);
  a Diffuse BSDF has none, so without them zero glossy bounces is exact;
- transmission bounces only with refractive materials; the generator has none (panes are thin
  glass: straight transmission plus a mirror lobe), so they are always 0;
- transparent bounces only with windows (their panes, glazed or open, are transparent surfaces
  the camera and shadow rays cross; at most 2 on any path here, 4 allowed);
- reflective caustics (light reaching a diffuse surface by a glossy reflection: off a glossy
  floor onto the walls) only with glossy materials: `cuboidmaps bench synth` measured a 4 %
  bias in the faces' ambient of a glossy home without them, at no measurable cost; refractive
  caustics never (nothing refracts);
- volume bounces 0: no volumes;
- no glossy filtering (blur_glossy 0, as the reference): on 8 panoramas of 4 glossy homes
  (128x64, 16 spp, against 256-spp references) filtering raised the faces' ambient error from
  2.5 % to 4.2 % on average, worse on every one, and saved no time (docs/synthetic.md);
- kept approximations, measured by the bench against the reference: 8 diffuse bounces (the
  reference has 16) and the indirect clamp;
- passes: Combined, Depth (Z) and Object Index only (what rgb.exr, depth.exr, faces.exr use);
- per pass: Combined uses adaptive sampling (with >= 16 samples) and OpenImageDenoise with
  albedo and normal guides (below 512 samples), except on the pixels that show a fixture,
  which keep the undenoised value (emission is noise-free there; the denoiser only adds
  ringing, up to +8 % at a panel's edge); Depth and Object Index are data passes that
  Cycles writes from each pixel's first sample, so neither adaptive sampling nor denoising
  applies to them; pass_alpha_threshold 0 makes the panes write their depth and index;
- indirect sample clamp at 100 renderer units (100000 stored, twice the brightest fixture):
  Cycles' default of 10 would darken ordinary indirect light at this HDR scale.
"""
from __future__ import annotations

import copy

from .plan import HDR_SCALE, LIGHT_STRENGTH, HomePlan

#: Diffuse bounces: light reaching a space through a passageway from a lit neighbour takes at
#: least 2. With 4 the faces' ambient came out 4.6 % dark against 8 (bench synth, plain home)
#: for 8 % less render time (256x128, 16 spp); 8 it is, and the bench measures 8 against 16.
DIFFUSE_BOUNCES = 8
GLOSSY_BOUNCES = 2
TRANSPARENT_BOUNCES = 4
DENOISE_BELOW_SAMPLES = 512
ADAPTIVE_FROM_SAMPLES = 16
ADAPTIVE_THRESHOLD = 0.01
CLAMP_INDIRECT = 2.0 * LIGHT_STRENGTH[1] / HDR_SCALE
#: The Cycles properties each effect is made of. The first six are turned off when a scene does
#: not call for them; the last two are approximations every render keeps.
EFFECT_KEYS = {
    "glossy": ("glossy_bounces",),
    "transmission": ("transmission_bounces",),
    "transparent": ("transparent_max_bounces",),
    "reflective_caustics": ("caustics_reflective",),
    "refractive_caustics": ("caustics_refractive",),
    "volume": ("volume_bounces",),
    "deep_diffuse": ("diffuse_bounces",),
    "unclamped": ("sample_clamp_indirect",),
}
#: What `with_effect` accepts: an effect, or "denoising_off".
EFFECTS = (*EFFECT_KEYS, "denoising_off")


def select(plan: HomePlan, samples: int) -> dict:
    """Settings for every panorama of `plan` at `samples` samples per pixel.

    Returns {"cycles": {property: value} for scene.cycles, "view_layer": {property: value},
    "passes": {pass: how it is sampled}, "reasons": {setting: why}, "effects_off": [names]}.
    """
    if int(samples) < 1:
        raise ValueError(f"samples must be >= 1, got {samples}")
    samples = int(samples)
    glossy = plan.has_glossy
    refractive = plan.has_refractive
    windows = len(plan.windows) > 0
    adaptive = samples >= ADAPTIVE_FROM_SAMPLES
    denoise = samples < DENOISE_BELOW_SAMPLES
    gb = GLOSSY_BOUNCES if glossy else 0
    tb = 2 if refractive else 0
    cyc = {
        "samples": samples,
        "use_adaptive_sampling": adaptive,
        "adaptive_threshold": ADAPTIVE_THRESHOLD,
        "adaptive_min_samples": 0,
        "use_denoising": denoise,
        "denoiser": "OPENIMAGEDENOISE",
        "denoising_input_passes": "RGB_ALBEDO_NORMAL",
        "denoising_prefilter": "ACCURATE",
        "denoising_quality": "HIGH",
        "diffuse_bounces": DIFFUSE_BOUNCES,
        "glossy_bounces": gb,
        "transmission_bounces": tb,
        "transparent_max_bounces": TRANSPARENT_BOUNCES if windows else 0,
        "volume_bounces": 0,
        "max_bounces": DIFFUSE_BOUNCES + gb + tb,
        "caustics_reflective": glossy,
        "caustics_refractive": refractive,
        "blur_glossy": 0.0,
        "sample_clamp_direct": 0.0,
        "sample_clamp_indirect": CLAMP_INDIRECT,
        "use_light_tree": True,
    }
    reasons = {
        "glossy_bounces": ("glossy materials present (" + ", ".join(sorted(
            {m.kind for m in plan.materials.values() if m.kind in ("glossy", "thin_glass")})) + ")")
        if glossy else "no material has a glossy lobe",
        "transmission_bounces": "no refractive material (panes are thin glass)" if not refractive else "refractive material",
        "transparent_max_bounces": f"{len(plan.windows)} window pane(s)" if windows else "no windows",
        "caustics_reflective": "glossy materials reflect light onto diffuse faces" if glossy
        else "no glossy lobe: no reflective caustic path exists",
        "caustics_refractive": "no refractive material" if not refractive else "refractive material",
        "blur_glossy": "no filtering: it raised the faces' ambient error at 16 spp (docs/synthetic.md)",
        "diffuse_bounces": f"{DIFFUSE_BOUNCES}: the reference has 16 (bench synth measures the difference)",
        "volume_bounces": "no volumes",
        "use_adaptive_sampling": f"samples {'>=' if adaptive else '<'} {ADAPTIVE_FROM_SAMPLES}",
        "use_denoising": f"samples {'<' if denoise else '>='} {DENOISE_BELOW_SAMPLES}",
        "sample_clamp_indirect": "twice the brightest fixture: clamps fireflies only",
    }
    off = [e for e, on in (("glossy", glossy), ("transmission", refractive), ("transparent", windows),
                           ("reflective_caustics", glossy), ("refractive_caustics", refractive),
                           ("volume", False)) if not on]
    return {
        "cycles": cyc,
        "view_layer": {"use_pass_combined": True, "use_pass_z": True, "use_pass_object_index": True,
                       "pass_alpha_threshold": 0.0},
        "passes": {
            "Combined": {"adaptive_sampling": adaptive, "denoised": denoise,
                         **({"fixture_pixels": "undenoised (emission has no sampling noise)"} if denoise else {})},
            "Depth": {"source": "first sample of each pixel", "adaptive_sampling": False, "denoised": False},
            "IndexOB": {"source": "first sample of each pixel", "adaptive_sampling": False, "denoised": False},
        },
        "reasons": reasons,
        "effects_off": off,
        "approximations": ["deep_diffuse", "unclamped"],
    }


def reference(samples: int) -> dict:
    """Full effects, unclamped, no denoising, no adaptive stopping: the bench's reference."""
    cyc = {
        "samples": int(samples), "use_adaptive_sampling": False, "adaptive_threshold": ADAPTIVE_THRESHOLD,
        "adaptive_min_samples": 0, "use_denoising": False, "denoiser": "OPENIMAGEDENOISE",
        "denoising_input_passes": "RGB_ALBEDO_NORMAL", "denoising_prefilter": "ACCURATE", "denoising_quality": "HIGH",
        "diffuse_bounces": 16, "glossy_bounces": 8, "transmission_bounces": 8, "transparent_max_bounces": 16,
        "volume_bounces": 2, "max_bounces": 32, "caustics_reflective": True, "caustics_refractive": True,
        "blur_glossy": 0.0, "sample_clamp_direct": 0.0, "sample_clamp_indirect": 0.0, "use_light_tree": True,
    }
    return {"cycles": cyc, "view_layer": {"use_pass_combined": True, "use_pass_z": True,
                                          "use_pass_object_index": True, "pass_alpha_threshold": 0.0},
            "passes": {}, "reasons": {"all": "reference: every effect on"}, "effects_off": [], "approximations": []}


def _copy_effect(settings: dict, effect: str, source: dict) -> dict:
    s = copy.deepcopy(settings)
    c = s["cycles"]
    for k in EFFECT_KEYS[effect]:
        c[k] = source["cycles"][k]
    c["max_bounces"] = c["diffuse_bounces"] + c["glossy_bounces"] + c["transmission_bounces"]
    return s


def with_effect(settings: dict, effect: str) -> dict:
    """A copy of `settings` with one effect of EFFECT_KEYS set as in the reference;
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


def apply(scene, settings: dict) -> None:
    """Set `settings` (from `select` / `reference`) on a bpy scene and its first view layer."""
    for k, v in settings["cycles"].items():
        setattr(scene.cycles, k, v)
    vl = scene.view_layers[0]
    for k, v in settings["view_layer"].items():
        setattr(vl, k, v)
