"""The camera model: radiance -> optics -> sensor -> processing -> codes.

* :mod:`~simgen.camera.gsf` -- glare spread functions (models, TOML/NPY/EXR files, resampling);
* :mod:`~simgen.camera.convolve` -- full-size, no-wrap FFT convolution with cached spectra;
* :mod:`~simgen.camera.effects` -- the effect registry shared with the gap diagnosis;
* :mod:`~simgen.camera.sensor` -- the EMVA 1288 sensor model;
* :mod:`~simgen.camera.cfa` -- Bayer mosaic and demosaicing;
* :mod:`~simgen.camera.transfer` -- transfer functions, quantisation, the code encode/decode pair;
* :mod:`~simgen.camera.profile` -- camera profiles (``cameras/*.toml``);
* :mod:`~simgen.camera.model` -- :class:`Camera`, which chains them.
"""

from simgen.camera.model import Camera, CameraCapture, expose
from simgen.camera.profile import CameraProfile, list_profiles, load_profile

__all__ = ["Camera", "CameraCapture", "CameraProfile", "expose", "list_profiles",
           "load_profile"]
