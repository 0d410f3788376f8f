"""CO: the constrained-optimisation mode of iCOIL (reference planner + collision-avoiding MPC).

Modules: :mod:`~icoil.co.geometry` (poses, boxes, lot, footprint), :mod:`~icoil.co.planner`
(Hybrid A* + Reeds-Shepp), :mod:`~icoil.co.tracking` (references), :mod:`~icoil.co.mpc`
(CasADi/FATROP MPC), :mod:`~icoil.co.lowlevel` (command map), :mod:`~icoil.co.controller`
(the pure core ``COController``), :mod:`~icoil.co.plant` (numpy test double of the twin),
:mod:`~icoil.co.lot` (the shared lot as data). Heavy imports (CasADi) stay in their modules.
"""
