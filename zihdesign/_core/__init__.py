"""Layer 0: helpers every layer may use and that import nothing else from zihdesign.

- :mod:`zihdesign._core.io` -- the one atomic writer, output-set publishing, JSON loading
  and conversion of numpy values to JSON.
- :mod:`zihdesign._core.budget` -- memory and size budgets checked before work starts.
- :mod:`zihdesign._core.plot` -- :class:`ResultPlot`, what every ``plot()`` returns, and
  the drawing helpers (min/max envelope, DoS shading, the attempt axis).
- :mod:`zihdesign._core.warnings` -- the package's warning class.
"""
