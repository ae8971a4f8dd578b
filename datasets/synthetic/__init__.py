"""cuboidmaps.datasets.synthetic: procedural homes rendered with Blender Cycles, with exact truth.

- `plan`: the home generator (pure numpy from a seed: floor plan, passageways, windows, lights,
  materials, furniture, camera positions), the home's surfaces as axis-aligned rectangles, a
  numpy ray caster over them, and the truth it implies (visibility through passageways).
- `settings`: the Cycles settings each render gets, derived from the scene.
- `render_job`: the bpy side; runs only inside a `cuboidmaps.blender` child process.
- `generate`: the driver (presets, identity of an output folder, resume, the executor).
- `cli`, `bench`, `demo_stage`: `cuboidmaps synth`, `cuboidmaps bench synth`, the demo stage.

The driver side (everything but `render_job`) never imports bpy.
"""
