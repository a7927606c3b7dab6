"""Choice of the offscreen GL backend (socnav_mj.rendering) and its one-line failure."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from socnav_mj import rendering


def _probes(monkeypatch, egl: bool, osmesa: bool) -> None:
    monkeypatch.setattr(rendering, "_PROBES", {"egl": lambda: egl, "osmesa": lambda: osmesa})


def test_explicit_mujoco_gl_is_respected(monkeypatch):
    _probes(monkeypatch, egl=True, osmesa=True)
    env = {"MUJOCO_GL": "osmesa"}
    assert rendering.select_backend(env).name == "osmesa"
    assert env == {"MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}


def test_egl_first_then_osmesa(monkeypatch):
    _probes(monkeypatch, egl=True, osmesa=True)
    env: dict[str, str] = {}
    assert rendering.select_backend(env).name == "egl" and env["MUJOCO_GL"] == "egl"
    _probes(monkeypatch, egl=False, osmesa=True)
    env = {}
    assert rendering.select_backend(env).name == "osmesa"
    assert env == {"MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}


def test_no_backend_sets_nothing_and_names_the_packages(monkeypatch):
    _probes(monkeypatch, egl=False, osmesa=False)
    env: dict[str, str] = {}
    backend = rendering.select_backend(env)
    assert backend.name is None and env == {}
    monkeypatch.setattr(rendering, "_selected", backend)
    with pytest.raises(rendering.RenderingUnavailableError) as err:
        rendering.check_rendering()
    message = str(err.value)
    assert "\n" not in message
    assert "libegl1" in message and "libosmesa6" in message


def _clean_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}


def test_unset_mujoco_gl_renders_with_the_selected_backend():
    """A fresh interpreter with MUJOCO_GL unset picks a backend that renders a frame."""
    code = ("import os, socnav_mj\nfrom socnav_mj.rendering import check_rendering\n"
            "b = check_rendering(32)\nprint(b.name, os.environ['MUJOCO_GL'])")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], env=_clean_env(), capture_output=True,
                         text=True, timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    name, env_value = out.stdout.split()
    assert name == env_value and name in ("egl", "osmesa")


def test_broken_explicit_backend_fails_in_one_line():
    """MUJOCO_GL naming a backend whose library is absent: exit 2 and what to install, no traceback."""
    missing = "osmesa" if not rendering._osmesa_works() else ("egl" if not rendering._egl_works() else None)
    if missing is None:
        pytest.skip("both EGL and OSMesa work here: no absent backend to select")
    env = {**_clean_env(), "MUJOCO_GL": missing}
    out = subprocess.run([sys.executable, "-m", "socnav_mj.cli", "check-rendering"], env=env,
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert "apt-get install" in out.stderr and len(out.stderr.strip().splitlines()) == 1
