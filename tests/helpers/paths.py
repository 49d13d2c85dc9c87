"""Paths of the repository's and the tests' files."""
import os

TESTS = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ROOT = os.path.dirname(TESTS)
#: The shipped scenes (scenes/ at the repository's top level).
SCENES = os.path.join(ROOT, "scenes")
#: Path-traced references of the shipped scenes (make references).
REFERENCES = os.path.join(TESTS, "references")
#: The mpmath kernel reference and other stored data.
DATA = os.path.join(TESTS, "data")
#: Stock plugins only: a diffuse quad under a rectangular area light, 32 x 24 pixels.
STOCK_SCENE = os.path.join(TESTS, "scenes", "stock_quad.xml")


def scene(name):
    """The shipped scene ``name`` (without ``.xml``)."""
    return os.path.join(SCENES, name + ".xml")
