"""Command line of :mod:`tpc_core.results.claims` (``--help`` and its docstring say what it does)."""

from tpc_core.results.claims import main

if __name__ == "__main__":
    main()
