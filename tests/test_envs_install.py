"""A plain ``pip install .`` (no extras) makes every MuJoCo suite and runs SACMelts.

Installing into a fresh venv would download gigabytes (torch), so the test simulates one instead: it follows
``install_requires`` of this tree's ``setup.cfg`` through the installed distributions' own requirements (with the
extras each requirement asks for) and runs a subprocess in which every installed distribution outside that closure
cannot be imported. An import the plain install would lack (gymnasium's MuJoCo renderer needs ``imageio``, which
only ``gymnasium[mujoco]`` brings) then fails as it would for a user.
"""

from __future__ import annotations

import configparser
import importlib.metadata as metadata
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

packaging_requirements = pytest.importorskip("packaging.requirements")
packaging_utils = pytest.importorskip("packaging.utils")

ROOT = Path(__file__).resolve().parents[1]
OWN_DISTRIBUTION = "sb3-melts"


def install_requires() -> list[str]:
    """:return: the ``install_requires`` lines of this tree's setup.cfg"""
    setup_cfg = ROOT / "setup.cfg"
    if not setup_cfg.is_file():
        pytest.skip("setup.cfg is not next to the tests (installed from a wheel)")
    parser = configparser.ConfigParser()
    parser.read(setup_cfg, encoding="utf-8")
    lines = parser.get("options", "install_requires").splitlines()
    return [line.split("#", 1)[0].strip() for line in lines if line.split("#", 1)[0].strip()]


def requirement_closure(requirements: list[str]) -> set[str]:
    """
    :param requirements: requirement strings (PEP 508)
    :return: canonical names of the distributions a pip install of them brings (those installed here)
    """
    Requirement = packaging_requirements.Requirement
    canonical = packaging_utils.canonicalize_name
    todo = [(Requirement(text), ("",)) for text in requirements]
    extras_of: dict[str, set[str]] = {}
    while todo:
        requirement, parent_extras = todo.pop()
        if requirement.marker is not None and not any(requirement.marker.evaluate({"extra": e}) for e in parent_extras):
            continue
        name = canonical(requirement.name)
        wanted = set(requirement.extras)
        if name in extras_of and wanted <= extras_of[name]:
            continue
        extras_of.setdefault(name, set()).update(wanted)
        try:
            texts = metadata.requires(name) or []
        except metadata.PackageNotFoundError:
            continue  # not installed here, so nothing of it can be imported anyway
        todo += [(Requirement(text), ("", *extras_of[name])) for text in texts]
    return set(extras_of)


def modules_outside(allowed: set[str]) -> list[str]:
    """
    :param allowed: canonical distribution names
    :return: top-level modules that only distributions outside ``allowed`` provide
    """
    canonical = packaging_utils.canonicalize_name
    return sorted(
        module
        for module, distributions in metadata.packages_distributions().items()
        if not any(canonical(d) in allowed for d in distributions) and module not in sys.stdlib_module_names
    )


RUN_WITHOUT = textwrap.dedent("""
    import sys
    BLOCKED = frozenset(sys.argv[1].split(","))
    AT_START = set(sys.modules)  # what site's .pth files imported before this line is not the package's doing

    class PlainInstall:  # wraps a finder: blocked modules are not found, as if not installed (find_spec gives None)

        def __init__(self, finder):
            self.finder = finder

        def find_spec(self, name, path=None, target=None):
            if name.partition(".")[0] in BLOCKED:
                return None
            return self.finder.find_spec(name, path, target)

        def __getattr__(self, attribute):
            return getattr(self.finder, attribute)

    sys.meta_path[:] = [PlainInstall(finder) for finder in sys.meta_path]
    import gymnasium as gym
    import melts_envs
    for env_id in ("MeltsCheetah8-v0", "MeltsHopperVel-v0", "MeltsAntGoalVel-v0"):
        env = gym.make(env_id)
        env.reset(seed=0)
        env.step(env.action_space.sample())
    from sb3_melts import SACMelts
    model = SACMelts("MlpPolicy", "MeltsCheetah8-v0", learning_starts=8, train_freq=8, gradient_steps=1, batch_size=8,
                     buffer_size=100, context_size=2, latent_dim=2,
                     task_inference_kwargs=dict(batch_size=8, encoder_hidden_dim=8),
                     policy_kwargs=dict(net_arch=[8]), seed=0, device="cpu")
    model.learn(16)
    loaded = [m for m in BLOCKED if m in sys.modules and m not in AT_START]
    assert not loaded, loaded
    print("PLAIN INSTALL OK")
    """)


def run_as_plain_install(blocked: list[str]) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]), "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-c", RUN_WITHOUT, ",".join(blocked)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def test_install_requires_bring_what_the_mujoco_suites_and_sacmelts_import() -> None:
    allowed = requirement_closure(install_requires()) | {OWN_DISTRIBUTION}
    blocked = modules_outside(allowed)
    assert "pytest" in blocked and "matplotlib" in blocked  # the simulation does block what only extras bring
    result = run_as_plain_install(blocked)
    assert result.returncode == 0 and "PLAIN INSTALL OK" in result.stdout, result.stderr[-3000:]
    assert "imageio" not in blocked  # gymnasium's MuJoCo renderer imports it at import time


def test_the_simulated_plain_install_fails_without_gymnasium_mujoco() -> None:
    """The check above can fail: with plain ``gymnasium`` (no ``[mujoco]``) making a MuJoCo suite lacks imageio."""
    requirements = [r.replace("gymnasium[mujoco]", "gymnasium") for r in install_requires()]
    allowed = requirement_closure(requirements) | {OWN_DISTRIBUTION}
    assert "imageio" not in allowed
    result = run_as_plain_install(modules_outside(allowed))
    assert result.returncode != 0 and "ModuleNotFoundError: No module named 'imageio'" in result.stderr
