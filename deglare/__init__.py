"""deglare: glare-reduction methods (pure functions on arrays) and their scoring.

Every method has the signature ``method(image, gsf, *, saturation, **params) -> image`` on
``H x W x C`` float arrays and declares its stage: ``linear`` (before the transfer function, the
"glare reduction A" of Alam, Kaleem and Kelouwani (2024)) or ``encoded`` (after it, "B"). See
:mod:`deglare.methods`.
"""

__version__ = "0.1.0"
