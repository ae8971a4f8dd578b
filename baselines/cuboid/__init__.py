"""The thesis's cuboid model (§3.3.2): data, network, scoring, the `cuboid` method, its bench and
demo stages. docs/training.md."""
