"""The benchmark harness behind ``vargain bench`` (:mod:`orchestrator.benchmarks.harness`).

It is a subpackage of the product, not a script of the repository's
``benchmarks/`` folder, because ``vargain bench`` must work from an installed
wheel: ``[tool.setuptools.packages.find]`` installs ``orchestrator*`` and
nothing of ``benchmarks/``.  The standalone benchmark scripts in
``benchmarks/`` (repository only) import the harness from here.  Nothing else
of the product imports it (``tests/orchestrator/test_layout.py``).
"""
