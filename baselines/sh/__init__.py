"""cuboidmaps.baselines.sh: the `local-sh` baseline (after Garon et al. 2019): the crop and the
query's coordinates to spherical-harmonic coefficients at the point (docs/parametric_sh.md).

- `harmonics`: real SH basis, projection of a map, irradiance (Ramamoorthi-Hanrahan), a
  rendered diffuse sphere.
- `method`: the Method (train / load / predict / representation).
"""
