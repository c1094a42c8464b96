"""Data shipped inside the package, read with :mod:`importlib.resources`.

``weather/``: the Oslo Blindern typical year (TMYx) that the emulated house,
the demo and the paper's experiment run on by default (see its NOTICE).
"""
