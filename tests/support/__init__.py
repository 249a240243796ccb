"""Code the tests and benchmarks share that is not part of the extension (never shipped:
the manifest excludes /tests/). Import it as `tests.support.<module>` with the repository
root on sys.path (tests/conftest.py and every benchmark put it there)."""
