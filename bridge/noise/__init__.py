"""The analog link's noise model: what the video path between the two PCs does to a frame.

* `bridge.noise.config`: `NoiseConfig`, the parameters of every effect, and the named presets;
* `bridge.noise.effects`: the effects of the chain, one function each;
* `bridge.noise.line_pass`: the per-line pass over a frame (compiled, with its numpy reference);
* `bridge.noise.link`: `AnalogLink`, which applies them in order, frame after frame;
* `bridge.noise.record`: `NoiseRecord`, what was injected, as written into the frame header.
"""
