"""Neural Illumination++ (Song & Funkhouser 2019 as the thesis retrained it, §4.1): the geometry
warp (warp.py), the partial-convolution inpainting U-Net (net.py), the `ni++` method (method.py)
and the warp bench (bench.py). docs/ni.md."""
