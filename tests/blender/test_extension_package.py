"""Build the extension as a release is built (tools/build_package.py: Blender's own tooling,
scipy wheels bundled), install it into a throw-away user directory, enable it, use it,
disable it.  Catches absolute imports, files missing
from the package and manifest mistakes before users do."""

import json
import os
import subprocess
import sys
import textwrap
import zipfile

import pytest

bpy = pytest.importorskip("bpy")

MODULE = "bl_ext.user_default.place_demonstrator"

INSTALL_SCRIPT = textwrap.dedent("""
    import json, os, sys
    import bpy, addon_utils
    zip_path, bvh_path = sys.argv[1], sys.argv[2]
    repos = bpy.context.preferences.extensions.repos
    out = {"user_repo": next(r.directory for r in repos if r.module == "user_default")}
    out["install"] = sorted(bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo="user_default", enable_on_install=True))
    mod = %(module)r
    out["enabled"] = mod in bpy.context.preferences.addons
    out["loaded"] = list(addon_utils.check(mod))
    out["operator"] = hasattr(bpy.types, "PLACE_OT_import_bvh_demonstrator")
    out["operator_props"] = sorted(p.identifier for p in
                                   bpy.ops.place.import_bvh_demonstrator.get_rna_type().properties)
    out["module_file"] = sys.modules[mod].__file__ if mod in sys.modules else None
    if bvh_path:
        bpy.ops.wm.read_homefile(use_empty=True)
        out["run"] = sorted(bpy.ops.place.import_bvh_demonstrator(filepath=bvh_path))
        obj = bpy.context.view_layer.objects.active
        out["tracks"] = [t.name for t in obj.animation_data.nla_tracks]
    bpy.ops.preferences.addon_disable(module=mod)
    out["disabled"] = mod not in bpy.context.preferences.addons
    out["operator_after_disable"] = hasattr(bpy.types, "PLACE_OT_import_bvh_demonstrator")
    bpy.ops.preferences.addon_enable(module=mod)          # register again after unregister
    out["re_enabled"] = hasattr(bpy.types, "PLACE_OT_import_bvh_demonstrator")
    bpy.ops.preferences.addon_disable(module=mod)
    out["re_disabled"] = not hasattr(bpy.types, "PLACE_OT_import_bvh_demonstrator")
    print("RESULT " + json.dumps(out))
""") % {"module": MODULE}


@pytest.fixture(scope="module")
def package(built_package):
    return built_package


def test_package_holds_the_extension_and_no_dev_files(package):
    names = zipfile.ZipFile(package).namelist()
    for required in ("blender_manifest.toml", "__init__.py", "place_addon/__init__.py",
                     "place_addon/core/bvh.py", "place_addon/blender/__init__.py",
                     "place_addon/blender/bake.py"):
        assert required in names
    for name in names:
        assert not name.startswith(("tests/", "bench/", "tools/", ".git", ".ci/")), name
        assert "__pycache__" not in name, name
    wheels = sorted(n for n in names if n.startswith("wheels/"))
    # scipy for Python 3.11 and 3.13 of this platform; numpy comes with Blender
    assert [n.split("-")[:3] for n in wheels] == [["wheels/scipy", "1.17.1", "cp311"],
                                                  ["wheels/scipy", "1.17.1", "cp313"]], wheels
    assert not any("numpy" in n for n in names), names


def test_install_enable_use_disable(package, tmp_path, cmu_dir):
    user = tmp_path / "user"
    env = dict(os.environ)
    for var, sub in (("BLENDER_USER_RESOURCES", "resources"), ("BLENDER_USER_CONFIG", "config"),
                     ("BLENDER_USER_SCRIPTS", "scripts"), ("BLENDER_USER_DATAFILES", "datafiles"),
                     ("BLENDER_USER_EXTENSIONS", "extensions")):
        env[var] = str(user / sub)
    env.pop("PYTHONPATH", None)           # the installed copy must work on its own
    script = tmp_path / "install.py"
    script.write_text(INSTALL_SCRIPT)
    bvh = os.path.join(cmu_dir, "131_01.bvh")
    proc = subprocess.run([sys.executable, str(script), package, bvh], cwd=str(tmp_path), env=env,
                          capture_output=True, text=True, timeout=300)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log
    assert "Traceback" not in log, log
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT "))
    res = json.loads(line[len("RESULT "):])
    assert res["user_repo"].startswith(str(user)), res      # the real user folder is untouched
    assert res["install"] == ["FINISHED"]
    assert res["enabled"] and res["loaded"] == [True, True]
    assert res["module_file"].startswith(str(user)), res    # imported from the installed package
    assert res["operator"]
    assert {"filepath", "scale", "body", "track_name"} <= set(res["operator_props"])
    assert res["run"] == ["FINISHED"] and res["tracks"] == ["PLACE"]
    assert res["disabled"] and not res["operator_after_disable"]
    assert res["re_enabled"] and res["re_disabled"]


def test_package_asks_for_files_only_and_its_code_reads_no_network(package):
    import ast
    import tomllib
    with zipfile.ZipFile(package) as z:
        manifest = tomllib.loads(z.read("blender_manifest.toml").decode("utf-8"))
        sources = {n: z.read(n).decode("utf-8") for n in z.namelist() if n.endswith(".py")}
    assert set(manifest["permissions"]) == {"files"}, manifest["permissions"]
    network = {"socket", "ssl", "http", "urllib", "requests", "ftplib", "smtplib", "asyncio"}
    for name, text in sources.items():
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                mods = [node.module or ""]
            else:
                continue
            assert not {m.split(".")[0] for m in mods} & network, (name, mods)
