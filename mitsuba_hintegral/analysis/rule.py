"""The acceptance rule's constants, shared by :mod:`.compare` (which applies them) and
:mod:`.figures` (which draws the z-map against the threshold); see :mod:`.compare` for what each
one means and why it has this value."""

#: a pixel passes when |z| <= Z_THRESHOLD in every channel
Z_THRESHOLD = 4.0
#: the variance floor's relative term r: sigma >= r |B|
REL_FLOOR = 1e-3
#: the variance floor's absolute term a: sigma >= a mean|B|
ABS_FLOOR = 1e-3
#: the z-test passes when at least this fraction of the pixels pass
MIN_PASS_FRACTION = 0.9975
#: the bias check passes when |bias| <= BIAS_K SE + BIAS_TOL
BIAS_K = 1.0
BIAS_TOL = 1e-3
