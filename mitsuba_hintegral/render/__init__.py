"""The renderer. Each module's first docstring says what it does and which others it uses;
imports run one way (no module imports, at the top or inside a function, one that imports it):

* plugins: ``hintegral`` (:mod:`.integrator`: the plugin class, ``sample()``), ``ttphong``
  (:mod:`.bsdf`), ``ttarea`` (:mod:`.emitter`); registration (:mod:`.plugins`), the scene-loader
  workaround (:mod:`.loader`), which scenes the integrator accepts (:mod:`.scene_support`);
* the edge loop: :mod:`.edge_loop` (the primal loops over the flat edge buffer),
  :mod:`.adjoint_loop` (its hand-written adjoint, beside :mod:`.adjoint`, the forward and
  reverse-mode render passes), :mod:`.edge_forms` (one edge's terms by its group's form),
  :mod:`.group` (per light group: reference point, forms, the culls), :mod:`.group_bounds`
  (bounds from a group's bounding sphere), :mod:`.reads` (reading the edge buffer),
  :mod:`.jit` (shared Dr.Jit helpers, the AD-aware conditional);
* shadows and Monte Carlo lanes: :mod:`.shadows`, :mod:`.spherical_sampling`, :mod:`.fallback`;
* the edge buffer: :mod:`.edge_topology` (gathered at render time), :mod:`.polygons` (light
  polygons, host side);
* lobe integrals: :mod:`.geometry` (whole polygons, ``lobe_integral``), :mod:`.small_light`
  (the fan rule, the lobe's frame), :mod:`.arcs` (one edge's terms).

Imports :mod:`mitsuba_hintegral.kernel`; nothing here imports the reference tooling.
"""
