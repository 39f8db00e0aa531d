"""Command line of :mod:`tpc_core.results.preset_curves` (``--help`` and its docstring say what it does)."""

from tpc_core.results.preset_curves import main

if __name__ == "__main__":
    main()
