"""Sim-to-real gap diagnosis: where the gap lies and which unmodelled effect explains it.

* :mod:`~simgen.gap.diagnose` -- the gap problem, candidate fitting and the validation;
* :mod:`~simgen.gap.pairs` -- real photo pairs (flare and clear shots of one view);
* :mod:`~simgen.gap.report` -- the written reports: plots, Markdown, report directories.
"""
