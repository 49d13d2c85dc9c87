"""Image analysis: statistics of an image against a reference and the one acceptance rule
(:mod:`.compare`, its constants in :mod:`.rule`), and every figure (:mod:`.figures`, one tone map). Imports
:mod:`mitsuba_hintegral.io` only (neither the renderer nor the reference tooling)."""
