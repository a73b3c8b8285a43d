# The Python API, notebook-ready: run it from the repository root
# (tests/test_api.py runs this file as it is written).
import localillum as li

scene = li.load("examples/floating_sphere.xml", radius=0.5)  # as -D radius=0.5
print(scene)

img = li.render(scene, shading="gouraud", shadows=True, spp=4, resolution=(160, 120))
beauty = img.layers["beauty"]  # NumPy, (H, W, 3) float32, linear Rec. 709
print(beauty.shape, beauty.dtype, sorted(img.layers))
img.save("sphere.exr")  # every layer, typed header attributes (as `localillum render`)
img.save("sphere.png")  # an sRGB preview
img  # noqa: B018 - in Jupyter the cell shows the picture (Image._repr_png_)

rep = li.validate("examples/floating_sphere.xml", quick=True)
for r in rep.to_dict()["scenes"][0]["results"]:
    print(f"{r['label']:40s} ΔE2000 {r['metrics']['delta_e2000_mean']:.3f}")
rep.save("sphere-report")  # report.html, report.md, report.json and the EXRs
