"""The OpenEXR library's diagnostics never reach stdout, whatever the buffering of Python's streams.

The bindings print a warning for a truncated file through Python's ``sys.stdout``; with
``PYTHONUNBUFFERED`` unset and stdout a pipe that text sits in Python's buffer, so it must be
flushed into the redirection before the descriptors are restored, or it comes out later, in front
of the ``--json`` output.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np

from simgen.io.exr import write_exr

SCRIPT = textwrap.dedent("""
    import sys
    from simgen.cli import main
    from simgen.errors import InputError
    from simgen.io.exr import read_exr

    try:
        read_exr(sys.argv[1])  # truncated: the C library warns
    except InputError:
        pass
    else:
        raise SystemExit("the truncated EXR was read")
    raise SystemExit(main(["expose", sys.argv[2], "--camera", "ids_ui3860cp", "--exposure-ms", "1",
                           "--json", "--out", sys.argv[3]]))
""")


def _env_without_unbuffered():
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = os.pathsep.join([repo] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH")
                                                  else []))
    return env


def test_json_stdout_stays_pure_when_a_c_library_warns_and_stdout_is_buffered(tmp_path):
    rng = np.random.default_rng(0)
    good = tmp_path / "rad.exr"
    write_exr(good, (0.5 + rng.random((16, 24, 3))).astype(np.float32))
    bad = tmp_path / "bad.exr"
    write_exr(bad, rng.random((16, 24, 3)).astype(np.float32))
    b = bad.read_bytes()
    bad.write_bytes(b[: len(b) // 2])
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(bad), str(good), str(tmp_path / "o.png")],
                       capture_output=True, text=True, env=_env_without_unbuffered(), timeout=120)
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)  # the whole of stdout: nothing in front, nothing after
    assert rep["camera"] == "ids_ui3860cp"
    assert (tmp_path / "o.png").is_file()
