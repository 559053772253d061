"""The method registry: name -> :class:`Method` (stage, function, parameter documentation).

Every method has one signature::

    func(image: H x W x C float array, gsf: simgen.camera.gsf.GSF | None, *, saturation: float | None,
         **params) -> H x W x C float32

``stage`` is ``"linear"`` (before the transfer function, on radiance-proportional data such as DN:
"glare reduction A" of Alam, Kaleem and Kelouwani (2024)) or ``"encoded"`` (after it, on values
in [0, 1]: "B"). How each stage is run: :mod:`deglare.methods.dispatch`.

Plug-ins: ``get_method("package.module:function")`` imports a user's own method (for example a
wrapper around a network such as PFFNet or C2PNet with local weights). The object may be a
:class:`Method`, or a callable with the signature above; a callable's stage is its ``stage``
attribute (default ``"encoded"``: networks are trained on encoded images) and whether it needs
a GSF its ``needs_gsf`` attribute (default False).
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass, field

from deglare.methods import dehaze, local_laplacian, richardson_lucy, spa, talvala, unsharp, wiener
from simgen.errors import InputError

STAGES = ("linear", "encoded")


@dataclass(frozen=True)
class Method:
    name: str
    stage: str  # "linear" | "encoded"
    func: Callable
    params: dict = field(default_factory=dict)  # parameter name -> documentation (with default)
    needs_gsf: bool = False
    doc: str = ""

    def __call__(self, image, gsf=None, *, saturation=None, **params):
        return self.func(image, gsf, saturation=saturation, **params)


def _first_line(mod) -> str:
    return (mod.__doc__ or "").strip().splitlines()[0]


METHODS: dict[str, Method] = {
    "spa": Method("spa", "linear", spa.spa, spa.PARAMS, True, _first_line(spa)),
    "wiener": Method("wiener", "linear", wiener.wiener, wiener.PARAMS, True, _first_line(wiener)),
    "talvala": Method("talvala", "linear", talvala.talvala, talvala.PARAMS, True,
                      _first_line(talvala)),
    "richardson_lucy": Method("richardson_lucy", "linear", richardson_lucy.richardson_lucy,
                              richardson_lucy.PARAMS, True, _first_line(richardson_lucy)),
    "dehaze": Method("dehaze", "encoded", dehaze.dehaze, dehaze.PARAMS, False,
                     _first_line(dehaze)),
    "unsharp": Method("unsharp", "encoded", unsharp.unsharp, unsharp.PARAMS, False,
                      _first_line(unsharp)),
    "local_laplacian": Method("local_laplacian", "encoded", local_laplacian.local_laplacian,
                              local_laplacian.PARAMS, False, _first_line(local_laplacian)),
}


def get_method(name: str) -> Method:
    """A registered method by name, or a plug-in ``module:function`` (see module docstring)."""
    if not isinstance(name, str) or not name:
        raise InputError(f"method {name!r}: expected a name or module:function")
    if name in METHODS:
        return METHODS[name]
    if ":" not in name:
        raise InputError(f"method {name!r} unknown (one of {', '.join(METHODS)}, "
                         "or module:function for a plug-in)")
    mod_name, _, attr = name.partition(":")
    if not mod_name or not attr:
        raise InputError(f"method {name!r}: plug-in must be written module:function")
    try:
        mod = importlib.import_module(mod_name)
    except Exception as exc:  # ImportError, or an error raised while importing the plug-in
        raise InputError(f"method {name!r}: cannot import module {mod_name!r} "
                         f"({type(exc).__name__}: {exc})") from None
    obj = mod
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise InputError(f"method {name!r}: module {mod_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    if isinstance(obj, Method):
        return obj
    if not callable(obj):
        raise InputError(f"method {name!r}: {attr!r} is not callable")
    stage = getattr(obj, "stage", "encoded")
    if stage not in STAGES:
        raise InputError(f"method {name!r}: stage {stage!r} must be one of {STAGES}")
    doc = (inspect.getdoc(obj) or "").strip().splitlines()
    return Method(name, stage, obj, dict(getattr(obj, "params", {}) or {}),
                  bool(getattr(obj, "needs_gsf", False)), doc[0] if doc else "")
