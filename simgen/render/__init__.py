"""Rendering: Mitsuba 3 light-group renders of the procedural scenes, with exact labels.

* :mod:`~simgen.render.renderer` -- variant selection, scene building, per-group renders;
* :mod:`~simgen.render.scenes` -- the tunnel and night-road builders and their recipes;
* :mod:`~simgen.render.analytic` -- an analytic HDR radiance map for checks without a render.
"""
