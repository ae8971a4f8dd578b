"""cuboidmaps.datasets.converters: public datasets (Structured3D, ZInD, Matterport3D) into the
raw format (docs/format.md), so that validate, label, pair and everything after run on them
unchanged. Each source's quirks: docs/converters.md."""
