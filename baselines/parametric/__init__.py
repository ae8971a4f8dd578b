"""cuboidmaps.baselines.parametric: the `parametric-lights` baseline (after Gardner et al. 2019
and EMLight): N lights with a 3D position, a size and an RGB, plus an ambient term, from the
crop; re-expressed at the query point and rendered as spherical Gaussians (docs/parametric_sh.md).

- `lights`: the lights' parametrisation and their re-expression at a point (torch).
- `method`: the Method (train / load / predict / representation).
"""
