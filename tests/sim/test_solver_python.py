"""The XPBD kernels' Python source runs as written (NUMBA_DISABLE_JIT=1) and gives the compiled
result: the solver stays debuggable, and numba changes nothing but speed (style rule 14)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np

import metacut as mc

STEP = textwrap.dedent(
    """
    import sys
    import numpy as np
    import metacut as mc
    organ = mc.load_organ(sys.argv[1])
    sim = mc.Simulation(organ, substeps=2, iterations=2)
    rest = sim.model.point_rest_positions
    sim.pin(region=mc.Box(rest.min(axis=0) - 1.0, [1.0, rest[:, 1].min() + 0.01, 1.0]))
    grasper = sim.add_grasper(jaw_radius=0.01, position=rest[np.argmax(rest[:, 1])])
    grasper.close()
    grasper.move_to(grasper.position + np.array([0.0, 0.002, 0.0]))
    sim.step(2)
    np.save(sys.argv[2], np.concatenate([sim.point_positions().ravel(), grasper.force]))
    """
)


def _run(organ_path: str, out: str, *, jit: bool) -> np.ndarray:
    env = dict(os.environ)
    if not jit:
        env["NUMBA_DISABLE_JIT"] = "1"
    subprocess.run([sys.executable, "-c", STEP, organ_path, out], env=env, check=True)
    return np.load(out)


def test_python_source_of_the_solver_matches_the_compiled_kernels(tmp_path):
    organ = mc.default_organ(spheres=30)
    path = str(tmp_path / "small.organ")
    organ.save(path)
    compiled = _run(path, str(tmp_path / "jit.npy"), jit=True)
    python = _run(path, str(tmp_path / "py.npy"), jit=False)
    assert np.abs(compiled).max() > 0.0
    np.testing.assert_allclose(python, compiled, rtol=0.0, atol=1e-12)
