"""Files: EXR images with per-pixel variance and metadata (:mod:`.exrio`), atomic output
(:mod:`.atomic`). Imports neither the renderer nor the reference tooling."""
