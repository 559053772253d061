"""File formats: OpenEXR and NPY (:mod:`~simgen.io.exr`), PNG (:mod:`~simgen.io.png`) and atomic
writes (:mod:`~simgen.io.atomic`: temporary name, then rename)."""
