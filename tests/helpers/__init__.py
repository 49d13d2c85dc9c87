"""Helpers shared by the tests, imported one way: ``from helpers import paths, command`` or
``from helpers.oracles import L_sum`` (tests/conftest.py puts tests/ on ``sys.path``).

* :mod:`.paths` -- where the repository's scenes, the test scenes, references and data are;
* :mod:`.command` -- the ``hintegral`` command in a subprocess, and its one-line error contract;
* :mod:`.bruteforce` -- brute-force quadrature of lobe integrals over polygons (independent of
  the package's geometry);
* :mod:`.oracles` -- positive-term sums and ``betainc`` for the H-integral (independent of the
  kernels).
"""
