"""Build the installable extension packages, one per platform, with scipy bundled.

    python tools/build_package.py [--platform linux-x64 ...] [--output-dir dist]

Run it with a Python that has the ``bpy`` module (e.g. ``.venv/py311-bpy45/bin/python``):
Blender's own extension tool (``blender_ext.py build --split-platforms``, shipped inside
``bpy``) makes the packages, so they are exactly what ``blender --command extension build``
would make.  ``--blender-ext PATH`` names that tool explicitly.

The scipy wheels listed in ``blender_manifest.toml`` are pinned by name and sha256 in
``tools/package_wheels.sha256``.  They are downloaded with pip from PyPI into
``build/wheels/`` when absent (a wheel already there is used only if its hash matches), then
the source tree is staged into ``build/stage/`` with the wheels under ``wheels/``, every file
stamped with one fixed time (``SOURCE_DATE_EPOCH``, else the last commit's time), so the same
commit and pins give packages with the same files and file times (only the manifest entry that
Blender's tool rewrites carries the build time).  numpy is not bundled: Blender ships it.

Prints one line per package (name, size, sha256) and writes ``SHA256SUMS`` beside them.
Exit status 0 on success, 1 with one line on stderr saying what failed.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MANIFEST = "blender_manifest.toml"
LOCK = os.path.join(REPO, "tools", "package_wheels.sha256")
# Top-level entries never copied into the stage (the manifest's exclusions drop the rest).
_NOT_STAGED = {".git", ".venv", "build", "dist", "out", ".pytest_cache", "__pycache__"}
# Blender platform -> how the matching wheels' platform tags look.
_PLATFORM_TAGS = {
    "linux-x64": re.compile(r"^manylinux.*_x86_64$"),
    "windows-x64": re.compile(r"^win_amd64$"),
    "macos-arm64": re.compile(r"^macosx_\d+_\d+_arm64$"),
    "macos-x64": re.compile(r"^macosx_\d+_\d+_x86_64$"),
}


class BuildError(Exception):
    """One line for the user: what failed and what to do."""


def read_manifest(repo=REPO) -> dict:
    with open(os.path.join(repo, MANIFEST), "rb") as fh:
        return tomllib.load(fh)


def read_lock(path=LOCK) -> dict:
    """Wheel file name -> sha256 (the ``sha256sum`` format)."""
    pins = {}
    with open(path, encoding="utf-8") as fh:
        for n, line in enumerate(fh, 1):
            if not line.strip():
                continue
            parts = line.split()
            if len(parts) != 2 or not re.fullmatch(r"[0-9a-f]{64}", parts[0]):
                raise BuildError(f"{path}:{n}: expected '<sha256>  <wheel file name>'")
            pins[parts[1]] = parts[0]
    return pins


def wheel_tags(filename: str) -> dict:
    """name, version, python, abi, platform tags of a wheel file name."""
    parts = filename[:-len(".whl")].split("-")
    if not filename.endswith(".whl") or len(parts) not in (5, 6):
        raise BuildError(f"{filename}: not a wheel file name")
    return {"name": parts[0], "version": parts[1], "python": parts[-3], "abi": parts[-2],
            "platform": parts[-1]}


def wheel_platform(filename: str) -> str:
    """The Blender platform a wheel is for (its first compressed platform tag decides)."""
    tags = wheel_tags(filename)["platform"].split(".")
    for platform, pattern in _PLATFORM_TAGS.items():
        if all(pattern.match(t) for t in tags):
            return platform
    raise BuildError(f"{filename}: platform tag matches none of {sorted(_PLATFORM_TAGS)}")


def sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def manifest_wheels(manifest: dict, pins: dict) -> list:
    """Wheel file names of the manifest, checked against the pins (same set, ./wheels/ paths)."""
    names = []
    for path in manifest.get("wheels", []):
        if not path.startswith("./wheels/") or "/" in path[len("./wheels/"):]:
            raise BuildError(f"{MANIFEST}: wheel {path!r} must be a file directly under ./wheels/")
        names.append(path[len("./wheels/"):])
    if set(names) != set(pins):
        missing, extra = sorted(set(names) - set(pins)), sorted(set(pins) - set(names))
        raise BuildError(f"{MANIFEST} wheels and {os.path.relpath(LOCK, REPO)} differ: "
                         f"unpinned {missing}, pinned but not listed {extra}")
    return names


def fetch_wheel(filename: str, expected_sha: str, wheel_dir: str) -> str:
    """The verified wheel in ``wheel_dir``, downloaded with pip when absent or wrong."""
    target = os.path.join(wheel_dir, filename)
    if os.path.isfile(target) and sha256(target) == expected_sha:
        return target
    tags = wheel_tags(filename)
    py = tags["python"]
    if not re.fullmatch(r"cp3\d+", py):
        raise BuildError(f"{filename}: only CPython wheels (cp3XX) can be fetched")
    os.makedirs(wheel_dir, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=wheel_dir, prefix=".download-") as tmp:
        cmd = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check", "--quiet",
               "--only-binary=:all:", "--no-deps", "--implementation", "cp",
               "--python-version", f"{py[2]}.{py[3:]}", "--abi", tags["abi"], "-d", tmp]
        for platform_tag in tags["platform"].split("."):
            cmd += ["--platform", platform_tag]
        cmd.append(f"{tags['name']}=={tags['version']}")
        proc = subprocess.run(cmd, capture_output=True, text=True)
        got = os.path.join(tmp, filename)
        if proc.returncode != 0 or not os.path.isfile(got):
            detail = (proc.stderr.strip().splitlines() or ["pip chose another file: " +
                                                            ", ".join(os.listdir(tmp))])[-1]
            raise BuildError(f"cannot download {filename} from PyPI ({detail}); "
                             f"check the network or put the file into {wheel_dir}")
        actual = sha256(got)
        if actual != expected_sha:
            raise BuildError(f"{filename}: sha256 {actual} is not the pinned {expected_sha}")
        os.replace(got, target)
    return target


def source_epoch(repo=REPO) -> int:
    if os.environ.get("SOURCE_DATE_EPOCH"):
        return int(os.environ["SOURCE_DATE_EPOCH"])
    proc = subprocess.run(["git", "-C", repo, "log", "-1", "--format=%ct"], capture_output=True,
                          text=True)
    if proc.returncode == 0 and proc.stdout.strip():
        return int(proc.stdout.strip())
    return 315532800                       # 1980-01-01, the earliest time a zip can hold


def _staged_manifest(text: str, platforms: list, wheels: list) -> str:
    """The manifest with only the chosen platforms and their wheels (all else verbatim)."""
    plat = "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]"
    whl = "wheels = [\n" + "".join(f'  "./wheels/{w}",\n' for w in wheels) + "]"
    text, n1 = re.subn(r"^platforms = \[[^\]]*\]", plat, text, count=1, flags=re.M)
    text, n2 = re.subn(r"^wheels = \[[^\]]*\]", whl, text, count=1, flags=re.M)
    if n1 != 1 or n2 != 1:
        raise BuildError(f"{MANIFEST}: needs one 'platforms = [...]' and one 'wheels = [...]' line")
    return text


def stage(repo: str, stage_dir: str, platforms: list, wheel_paths: list, epoch: int) -> None:
    if os.path.exists(stage_dir):
        shutil.rmtree(stage_dir)
    shutil.copytree(repo, stage_dir, symlinks=True,
                    ignore=lambda d, names: [n for n in names if n in _NOT_STAGED or n.endswith(".pyc")])
    os.makedirs(os.path.join(stage_dir, "wheels"))
    for path in wheel_paths:
        dst = os.path.join(stage_dir, "wheels", os.path.basename(path))
        try:
            os.link(path, dst)
        except OSError:
            shutil.copyfile(path, dst)
    with open(os.path.join(repo, MANIFEST), encoding="utf-8") as fh:
        text = _staged_manifest(fh.read(), platforms, [os.path.basename(p) for p in wheel_paths])
    with open(os.path.join(stage_dir, MANIFEST), "w", encoding="utf-8") as fh:
        fh.write(text)
    for root, dirs, files in os.walk(stage_dir):
        for name in files + dirs:
            path = os.path.join(root, name)
            if not os.path.islink(path):
                os.utime(path, (epoch, epoch))


def blender_ext_tool() -> str:
    try:
        import bpy
    except ImportError:
        raise BuildError("no bpy module in this Python: run with .venv/py311-bpy45/bin/python "
                         "or give --blender-ext PATH/TO/blender_ext.py") from None
    path = os.path.join(bpy.utils.system_resource('SCRIPTS'), "addons_core", "bl_pkg", "cli",
                        "blender_ext.py")
    if not os.path.isfile(path):
        raise BuildError(f"Blender's extension tool is not at {path}")
    return path


def build(platforms=None, output_dir=None, wheel_dir=None, blender_ext=None, repo=REPO) -> list:
    """Build the packages; returns [(path, sha256)] in platform order."""
    manifest = read_manifest(repo)
    pins = read_lock()
    wheels = manifest_wheels(manifest, pins)
    declared = manifest.get("platforms", [])
    platforms = list(platforms or declared)
    unknown = [p for p in platforms if p not in declared]
    if unknown:
        raise BuildError(f"platform {unknown[0]!r} is not in the manifest's {declared}")
    wanted = [w for w in wheels if wheel_platform(w) in platforms]
    for p in platforms:
        if not any(wheel_platform(w) == p for w in wanted):
            raise BuildError(f"{MANIFEST}: no wheel for platform {p}")
    build_dir = os.path.join(repo, "build")
    wheel_dir = wheel_dir or os.path.join(build_dir, "wheels")
    output_dir = os.path.abspath(output_dir or os.path.join(repo, "dist"))
    wheel_paths = [fetch_wheel(w, pins[w], wheel_dir) for w in wanted]
    stage_dir = os.path.join(build_dir, "stage")
    stage(repo, stage_dir, [p for p in declared if p in platforms], wheel_paths, source_epoch(repo))
    os.makedirs(output_dir, exist_ok=True)
    tool = blender_ext or blender_ext_tool()
    proc = subprocess.run([sys.executable, tool, "build", "--split-platforms", "--source-dir",
                           stage_dir, "--output-dir", output_dir], capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError("Blender's extension build failed: " +
                         " | ".join((proc.stdout + proc.stderr).strip().splitlines()[-3:]))
    out = []
    for p in platforms:
        path = os.path.join(output_dir, f"{manifest['id']}-{manifest['version']}-"
                                        f"{p.replace('-', '_')}.zip")
        if not os.path.isfile(path):
            raise BuildError(f"Blender's extension build made no {os.path.basename(path)}")
        out.append((path, sha256(path)))
    with open(os.path.join(output_dir, "SHA256SUMS.tmp"), "w", encoding="utf-8") as fh:
        fh.writelines(f"{digest}  {os.path.basename(path)}\n" for path, digest in out)
    os.replace(os.path.join(output_dir, "SHA256SUMS.tmp"), os.path.join(output_dir, "SHA256SUMS"))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--platform", action="append", choices=sorted(_PLATFORM_TAGS),
                    help="build only this platform (repeatable; default: every platform)")
    ap.add_argument("--output-dir", help="where the packages go (default: dist/)")
    ap.add_argument("--wheel-dir", help="wheel cache (default: build/wheels/)")
    ap.add_argument("--blender-ext", help="Blender's blender_ext.py (default: the bpy module's)")
    args = ap.parse_args(argv)
    try:
        built = build(args.platform, args.output_dir, args.wheel_dir, args.blender_ext)
    except BuildError as exc:
        print(f"build_package: {exc}", file=sys.stderr)
        return 1
    for path, digest in built:
        print(f"{os.path.relpath(path)}  {os.path.getsize(path) / 1e6:.1f} MB  sha256 {digest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
