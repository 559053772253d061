"""Exception types. Every message names the file, field or value at fault."""


class SimgenError(Exception):
    """Base class of all errors raised on bad input by simgen and deglare."""


class InputError(SimgenError, ValueError):
    """Bad input data: a file, field or value that cannot be used."""


class ProfileError(InputError):
    """A camera profile, GSF file or recipe with a missing or out-of-range field."""


def check_finite(arr, source) -> None:
    """Raise :class:`InputError` naming ``source``, the first non-finite value and its pixel (and
    how many there are) when ``arr`` (H x W x C) holds NaN or infinity."""
    import numpy as np

    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        names = ("y", "x", "c")[: len(idx)]
        at = ", ".join(f"{n}={i}" for n, i in zip(names, idx))
        raise InputError(f"{source}: non-finite value {arr[idx]} at pixel ({at}) "
                         f"({int(bad.sum())} such values)")
