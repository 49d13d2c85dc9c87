"""The renderer: the plugins ``ttphong`` (:mod:`.bsdf`), ``ttarea`` (:mod:`.emitter`) and
``hintegral`` (:mod:`.integrator`), the edge-by-edge lobe integrals (:mod:`.geometry`), light
polygons and the edge buffer (:mod:`.polygons`), which scenes the integrator accepts
(:mod:`.scene_support`), registration (:mod:`.plugins`) and the scene-loader workaround
(:mod:`.loader`). Imports :mod:`mitsuba_hintegral.kernel`; nothing here imports the reference
tooling.
"""
