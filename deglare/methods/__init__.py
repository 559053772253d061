"""Glare-reduction methods: pure functions on ``H x W x C`` arrays with one signature.

See :mod:`deglare.methods.registry` for the signature, the stages and plug-ins.
"""

from deglare.methods.registry import METHODS, STAGES, Method, get_method

__all__ = ["METHODS", "STAGES", "Method", "get_method"]
