"""The released package works where scipy is not installed: its bundled wheel provides it.

A throw-away virtual environment gets links to every package of the running bpy
environment except scipy (so ``import scipy`` fails there, which the test checks first).
In that interpreter the package built by tools/build_package.py is installed through
Blender's extension machinery into a temporary user folder, enabled, and Plan and Bake
runs on the living-room sample scene.  The scipy that planned must be the one Blender
unpacked from the package into the extensions' own site-packages.
"""

import json
import os
import subprocess
import sys
import sysconfig
import textwrap

import numpy
import pytest

bpy = pytest.importorskip("bpy")

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MODULE = "bl_ext.user_default.place_demonstrator"
SCENE = os.path.join(REPO, "sample_scenes", "living_room.blend")
_NOT_LINKED = ("scipy", "scipy.libs", "__pycache__")

PLAN_SCRIPT = textwrap.dedent("""
    import json, os, sys
    import bpy
    zip_path, scene_path = sys.argv[1], sys.argv[2]
    out = {}
    out["install"] = sorted(bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo="user_default", enable_on_install=True))
    out["enabled"] = %(module)r in bpy.context.preferences.addons
    bpy.ops.wm.open_mainfile(filepath=scene_path)
    out["plan"] = sorted(bpy.ops.place.plan_and_bake())
    arm = bpy.context.scene.place.armature
    track = arm.animation_data.nla_tracks.get("PLACE Demonstration")
    strip = track.strips[0]
    out["frames"] = [strip.frame_start, strip.frame_end]
    out["fcurves"] = sum(len(cb.fcurves) for layer in strip.action.layers
                         for st in layer.strips for cb in st.channelbags)
    out["markers"] = sorted(m.name for m in bpy.context.scene.timeline_markers)
    import numpy, scipy
    out["scipy"] = [scipy.__version__, scipy.__file__]
    out["numpy"] = [numpy.__version__, numpy.__file__]
    out["extensions"] = bpy.utils.user_resource('EXTENSIONS')
    print("RESULT " + json.dumps(out))
""") % {"module": MODULE}


def _site_packages(prefix):
    """Where a venv at ``prefix`` made from this interpreter keeps its site-packages."""
    rel = os.path.relpath(sysconfig.get_path("purelib"), sysconfig.get_path("data"))
    return os.path.join(prefix, rel)


@pytest.fixture(scope="module")
def python_without_scipy(tmp_path_factory):
    """A venv's python that sees this environment's packages (bpy, numpy, ...) but no scipy."""
    env_dir = tmp_path_factory.mktemp("venv-no-scipy")
    subprocess.run([sys._base_executable, "-m", "venv", "--without-pip", str(env_dir)], check=True,
                   capture_output=True, timeout=120)
    source = sysconfig.get_path("purelib")            # this environment's site-packages
    target = _site_packages(str(env_dir))
    assert os.path.isdir(target) and os.path.isdir(os.path.join(source, "bpy")), (source, target)
    for name in sorted(os.listdir(source)):
        if name in _NOT_LINKED or name.startswith("scipy-"):
            continue
        if name == "bpy":        # bpy locates Blender's data from its own folder: keep that real
            os.mkdir(os.path.join(target, name))
            for child in os.listdir(os.path.join(source, name)):
                os.symlink(os.path.join(source, name, child), os.path.join(target, name, child))
        else:
            os.symlink(os.path.join(source, name), os.path.join(target, name))
    return os.path.join(str(env_dir), "bin", "python")


def _env(user):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    for var, sub in (("BLENDER_USER_RESOURCES", "resources"), ("BLENDER_USER_CONFIG", "config"),
                     ("BLENDER_USER_SCRIPTS", "scripts"), ("BLENDER_USER_DATAFILES", "datafiles"),
                     ("BLENDER_USER_EXTENSIONS", "extensions")):
        env[var] = str(user / sub)
    return env


def test_the_bare_environment_has_bpy_and_numpy_but_no_scipy(python_without_scipy, tmp_path):
    probe = ("import importlib.util as u, bpy, numpy, sys; "
             "print(bpy.app.version_string, numpy.__version__, u.find_spec('scipy'))")
    proc = subprocess.run([python_without_scipy, "-c", probe], capture_output=True, text=True,
                          env=_env(tmp_path), cwd=str(tmp_path), timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == [*bpy.app.version_string.split(), numpy.__version__, "None"], \
        proc.stdout
    proc = subprocess.run([python_without_scipy, "-c", "import scipy"], capture_output=True,
                          text=True, env=_env(tmp_path), cwd=str(tmp_path), timeout=120)
    assert proc.returncode != 0 and "No module named 'scipy'" in proc.stderr, proc.stderr


def test_installed_package_plans_and_bakes_with_its_bundled_scipy(python_without_scipy,
                                                                  built_package, tmp_path):
    script = tmp_path / "plan.py"
    script.write_text(PLAN_SCRIPT)
    proc = subprocess.run([python_without_scipy, str(script), built_package, SCENE],
                          capture_output=True, text=True, env=_env(tmp_path / "user"),
                          cwd=str(tmp_path), timeout=600)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log
    assert "Traceback" not in log, log
    res = json.loads(next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))[7:])
    assert res["install"] == ["FINISHED"] and res["enabled"], res
    assert res["plan"] == ["FINISHED"], log
    # The wheel Blender unpacked from the package, in the extensions' own site-packages.
    wheel_site = os.path.join(res["extensions"], ".local", "lib",
                              f"python{sys.version_info[0]}.{sys.version_info[1]}", "site-packages")
    assert res["extensions"].startswith(str(tmp_path / "user")), res
    assert res["scipy"][0] == "1.17.1", res
    assert res["scipy"][1].startswith(wheel_site + os.sep), res
    # numpy is Blender's own (this environment's), not bundled.
    assert res["numpy"][0] == numpy.__version__, res
    assert not res["numpy"][1].startswith(res["extensions"]), res
    # A real bake: keys on the demonstrator's track and the event markers.
    assert res["frames"][1] - res["frames"][0] > 60, res
    assert res["fcurves"] > 50, res
    assert {"PLACE departure", "PLACE arrival", "PLACE stroke"} <= set(res["markers"]), res
