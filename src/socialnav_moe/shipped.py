"""The shipped foundation: the stand-ins of a profile's published checkpoints, committed.

The paper starts from published checkpoints (SigLIP, Phi-2, ...) and LLaVA ships its Step I
projector; the tiny profile ships its own stand-ins the same way, under
``foundation/<profile>/``, laid out as under ``results/<profile>/`` (``tokenizer``,
``siglip/pretrain_vision``, ``phi/pretrain_lm``, ``phi-siglip/align/model``,
``checks/visibility.json``, ...). ``manifest.json`` there records, per artifact, the rule that
built it, the settings of that rule and of every rule upstream of it (``settings``: the rules'
params, as the workflow computes them), the sha256 of each of its files, and, for the whole
folder, the code commit and the command that rebuilds it.

The workflow takes a shipped artifact when :func:`problem` finds none: its manifest entry's
settings equal the current ones and every file is there with its digest. A changed setting, a
missing or edited file rebuilds it (and says why); nothing is reused silently.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from pathlib import Path

from socialnav_moe.errors import InputError
from socialnav_moe.io import atomic_path, read_json, write_json

MANIFEST = "manifest.json"
ROOT = "foundation"
SKIP = (".snakemake_timestamp",)   # Snakemake's marker in a directory output: not the artifact's


def folder(profile: str) -> Path:
    return Path(ROOT) / profile


def files(path: Path) -> list[Path]:
    """The artifact's files under ``path`` (a folder's, sorted, or the file itself)."""
    if path.is_file():
        return [path]
    return sorted(f for f in path.rglob("*") if f.is_file() and f.name not in SKIP)


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def digests(path: Path) -> dict[str, str]:
    """``{relative name: sha256}`` of an artifact (a file: its own name)."""
    path = Path(path)
    if path.is_file():
        return {path.name: sha256(path)}
    return {f.relative_to(path).as_posix(): sha256(f) for f in files(path)}


def load_manifest(root: str | Path) -> dict | None:
    """The manifest of a shipped folder, None where there is none."""
    path = Path(root) / MANIFEST
    if not path.is_file():
        return None
    doc = read_json(path)
    if not isinstance(doc, dict) or not isinstance(doc.get("artifacts"), dict):
        raise InputError(path, "not a shipped-foundation manifest (no artifacts object)")
    return doc


def problem(root: str | Path, manifest: dict | None, name: str, settings: dict) -> str | None:
    """Why the shipped ``name`` cannot stand in for a build with ``settings`` (None: it can)."""
    if manifest is None:
        return f"no {Path(root) / MANIFEST}"
    entry = manifest["artifacts"].get(name)
    if entry is None:
        return "not in the manifest"
    if entry.get("settings") != settings:
        changed = sorted(k for k in {*settings, *entry.get("settings", {})}
                         if settings.get(k) != entry.get("settings", {}).get(k))
        return f"settings changed ({', '.join(changed)})"
    path = Path(root) / name
    for rel, digest in entry["files"].items():
        f = path if path.is_file() and rel == path.name else path / rel
        if not f.is_file():
            return f"{f} is missing"
        if sha256(f) != digest:
            return f"{f} differs from its manifest digest"
    return None


def unpack(shipped: str | Path, out: str | Path) -> list[str]:
    """Copy the shipped artifact ``shipped`` to ``out`` atomically, every file checked against the
    manifest of the folder above it; returns the files copied."""
    shipped, out = Path(shipped), Path(out)
    root = next((p for p in shipped.parents if (p / MANIFEST).is_file()), None)
    if root is None:
        raise InputError(shipped, f"no {MANIFEST} in a folder above it (not a shipped artifact)")
    entry = load_manifest(root)["artifacts"].get(shipped.relative_to(root).as_posix())
    if entry is None:
        raise InputError(root / MANIFEST, f"no artifact {shipped.relative_to(root).as_posix()!r}")
    got = digests(shipped) if shipped.exists() else {}
    if got != entry["files"]:
        bad = sorted(k for k in {*got, *entry["files"]} if got.get(k) != entry["files"].get(k))
        raise InputError(shipped, f"files differ from the manifest: {', '.join(bad)}")
    if shipped.is_file():
        with atomic_path(out) as tmp:
            shutil.copyfile(shipped, tmp)
        return [out.name]
    with atomic_path(out, is_dir=True) as tmp:
        for rel in entry["files"]:
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(shipped / rel, tmp / rel)
    return list(entry["files"])


def pack(results: str | Path, root: str | Path, artifacts: dict[str, dict], commit: str,
         command: str) -> dict:
    """Ship ``artifacts`` (``{name: {"rule", "settings"}}``, each built under ``results``) into
    ``root``: its files and a manifest, the whole folder replaced atomically."""
    results, root = Path(results), Path(root)
    manifest = {"commit": commit, "command": command, "artifacts": {}}
    with atomic_path(root, is_dir=True) as tmp:
        for name, meta in sorted(artifacts.items()):
            src = results / name
            if not src.exists():
                raise InputError(src, "not built (the foundation is shipped whole)")
            dst = tmp / name
            dst.parent.mkdir(parents=True, exist_ok=True)
            if src.is_file():
                shutil.copyfile(src, dst)
            else:
                for f in files(src):
                    (dst / f.relative_to(src)).parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(f, dst / f.relative_to(src))
            manifest["artifacts"][name] = {**meta, "files": digests(dst)}
        write_json(tmp / MANIFEST, manifest)
    return manifest


def canonical(settings: dict) -> dict:
    """``settings`` as the manifest stores them (JSON round trip: tuples become lists)."""
    return json.loads(json.dumps(settings, sort_keys=True))


# ----------------------------------------------------------------------------- subcommands
def unpack_main(args, ctx) -> int:
    """A shippable stage run with ``--shipped ARTIFACT``: its output copied from there."""
    copied = unpack(args.shipped, args.out)
    print(f"{args.command}: {len(copied)} file(s) from the shipped foundation {args.shipped} -> {args.out}",
          file=sys.stderr)
    return 0


def pack_main(args, ctx) -> int:
    """``ship-foundation``: the built artifacts of ``--results`` into ``--out`` with a manifest."""
    from socialnav_moe import tracking
    from socialnav_moe.io import parse_json

    artifacts = parse_json(args.artifacts, "--artifacts")
    command = (f"make foundation PROFILE={ctx.profile}  (snakemake --forceall --config profile={ctx.profile} "
               f"shipped_foundation=false -- {Path(args.out) / MANIFEST})")
    manifest = pack(args.results, args.out, artifacts, tracking.git_commit(), command)
    n = sum(len(a["files"]) for a in manifest["artifacts"].values())
    print(f"ship-foundation: {len(artifacts)} artifacts, {n} files -> {args.out}")
    return 0
