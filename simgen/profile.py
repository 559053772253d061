"""Import path kept for users: ``from simgen.profile import load_profile``.

The camera profiles live in :mod:`simgen.camera.profile`.
"""

from simgen.camera.profile import CameraProfile, list_profiles, load_profile

__all__ = ["CameraProfile", "list_profiles", "load_profile"]
