#!/usr/bin/env python3
"""Compares the x86_64 and aarch64 outputs of scripts/check-aarch64 (standard library only).

A and B each hold `drive/` (that binary's `synth`) and `run/` (its `run` on the SAME drive).

* run/intra.tum, run/extra.tum (the trajectories inT_C, extT_C): same timestamps, and the pose
  difference (translation norm, metres; rotation angle of q_a^-1 q_b, radians) is printed per
  file. Beyond --tol-m / --tol-rad, or a different frame count, is a FAILURE (exit 1).
* Everything else (synth drive: frames/, depth/, gt/, can.log ...; the run's overlays, stats;
  overlays-decoded/: each side's overlays.avi decoded back to PNGs) is reported, not judged: byte-equal or not; for PNGs the largest pixel difference and how many
  samples differ; for text the largest difference between numbers in the same place.
"""
import argparse
import math
import struct
import sys
import zlib
from pathlib import Path

# Files whose content is wall-clock timing, different on every run on any machine.
TIMING_FILES = {"stats.json"}


def read_tum(path):
    """TUM lines -> list of (t, (tx, ty, tz), (qx, qy, qz, qw))."""
    poses = []
    for line_no, line in enumerate(path.read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        v = line.split()
        if len(v) != 8:
            raise SystemExit(f"{path}:{line_no}: expected 8 numbers, got {len(v)}")
        n = [float(x) for x in v]
        poses.append((n[0], n[1:4], n[4:8]))
    return poses


def rot_angle(qa, qb):
    """Angle (rad) of the rotation q_a^-1 q_b between two quaternions (x, y, z, w).

    2 atan2(|v|, |w|) of the relative quaternion: exact down to ~1e-16 rad, where
    2 acos(q_a . q_b) cannot resolve angles below ~1e-8 rad.
    """
    na = math.sqrt(sum(c * c for c in qa))
    nb = math.sqrt(sum(c * c for c in qb))
    (ax, ay, az, aw), (bx, by, bz, bw) = [c / na for c in qa], [c / nb for c in qb]
    # conj(qa) * qb
    w = aw * bw + ax * bx + ay * by + az * bz
    x = aw * bx - bw * ax - (ay * bz - az * by)
    y = aw * by - bw * ay - (az * bx - ax * bz)
    z = aw * bz - bw * az - (ax * by - ay * bx)
    return 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), abs(w))


def compare_tum(a, b, tol_m, tol_rad):
    """Returns (ok, message)."""
    pa, pb = read_tum(a), read_tum(b)
    if len(pa) != len(pb):
        return False, f"{a.name}: {len(pa)} poses vs {len(pb)}"
    if not pa:
        return False, f"{a.name}: no poses (SLAM did not initialise; use a longer drive)"
    max_t = max_r = max_dt = 0.0
    worst = 0
    for i, ((ta, xa, qa), (tb, xb, qb)) in enumerate(zip(pa, pb)):
        max_dt = max(max_dt, abs(ta - tb))
        dt = math.dist(xa, xb)
        dr = rot_angle(qa, qb)
        if dt > max_t:
            worst = i
        max_t, max_r = max(max_t, dt), max(max_r, dr)
    ok = max_dt < 1e-6 and max_t <= tol_m and max_r <= tol_rad
    return ok, (
        f"{a.name}: {len(pa)} poses, max |dt| {max_dt:.3g} s, max translation diff {max_t:.3e} m, "
        f"max rotation diff {max_r:.3e} rad (largest translation diff at pose {worst}) -> {'ok' if ok else 'MISMATCH'}"
    )


def paeth(a, b, c):
    p = a + b - c
    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
    if pa <= pb and pa <= pc:
        return a
    return b if pb <= pc else c


def read_png(path):
    """Decodes a non-interlaced 8/16-bit PNG -> (width, height, samples per row list)."""
    data = path.read_bytes()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError("not a PNG")
    pos, idat, hdr = 8, [], None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + length]
        if kind == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        pos += 12 + length
    w, h, depth, ctype, _, _, interlace = hdr
    if interlace or depth not in (8, 16) or ctype == 3:
        raise ValueError(f"unsupported PNG (depth {depth}, colour type {ctype}, interlace {interlace})")
    chans = {0: 1, 2: 3, 4: 2, 6: 4}[ctype]
    bpp = chans * depth // 8
    stride = w * bpp
    raw = zlib.decompress(b"".join(idat))
    rows, prev = [], bytearray(stride)
    for y in range(h):
        f = raw[y * (stride + 1)]
        cur = bytearray(raw[y * (stride + 1) + 1 : (y + 1) * (stride + 1)])
        for i in range(stride):
            left = cur[i - bpp] if i >= bpp else 0
            up = prev[i]
            ul = prev[i - bpp] if i >= bpp else 0
            cur[i] = (cur[i] + (0, left, up, (left + up) // 2, paeth(left, up, ul))[f]) & 0xFF
        rows.append(cur)
        prev = cur
    if depth == 16:
        samples = [list(struct.unpack(f">{stride // 2}H", bytes(r))) for r in rows]
    else:
        samples = [list(r) for r in rows]
    return w, h, samples


def compare_png(a, b):
    try:
        wa, ha, sa = read_png(a)
        wb, hb, sb = read_png(b)
    except (ValueError, KeyError, zlib.error) as e:
        return f"not decoded ({e})"
    if (wa, ha) != (wb, hb):
        return f"size {wa}x{ha} vs {wb}x{hb}"
    diff = n = total = 0
    for ra, rb in zip(sa, sb):
        for x, y in zip(ra, rb):
            total += 1
            if x != y:
                n += 1
                diff = max(diff, abs(x - y))
    return f"pixels differ: {n}/{total} samples, max |diff| {diff}"


def numbers(text):
    out = []
    for tok in text.replace(",", " ").replace("=", " ").replace(":", " ").split():
        tok = tok.strip("[]{}()\"'")
        try:
            out.append(float(tok))
        except ValueError:
            out.append(tok)
    return out


def compare_text(a, b):
    ta, tb = numbers(a.read_text(errors="replace")), numbers(b.read_text(errors="replace"))
    if len(ta) != len(tb):
        return f"{len(ta)} tokens vs {len(tb)}"
    worst = 0.0
    for x, y in zip(ta, tb):
        if isinstance(x, float) and isinstance(y, float):
            if math.isfinite(x) and math.isfinite(y):
                worst = max(worst, abs(x - y))
            elif not (x == y or (math.isnan(x) and math.isnan(y))):
                return f"non-finite mismatch {x} vs {y}"
        elif x != y:
            return f"token {x!r} vs {y!r}"
    return f"same words, max numeric diff {worst:.3e}"


def report_tree(label, a, b):
    """Byte comparison of two output folders, with detail for what differs."""
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    other = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    missing = sorted(set(files) ^ set(other))
    equal, differ = 0, []
    for rel in files:
        if rel in missing:
            continue
        if (a / rel).read_bytes() == (b / rel).read_bytes():
            equal += 1
        else:
            differ.append(rel)
    print(f"{label}: {len(files)} files, {equal} byte-equal, {len(differ)} differ, {len(missing)} only on one side")
    for rel in missing:
        print(f"  only on one side: {rel}")
    by_folder = {}
    for rel in differ:
        by_folder.setdefault(rel.parent, []).append(rel)
    for folder, rels in sorted(by_folder.items()):
        pngs = [r for r in rels if r.suffix == ".png"]
        for rel in [r for r in rels if r.suffix != ".png"]:
            if rel.name in TIMING_FILES:
                print(f"  {rel}: differs (wall-clock timing, differs between any two runs)")
            elif rel.suffix in (".avi", ".mp4"):
                print(f"  {rel}: differs (encoded video)")
            else:
                print(f"  {rel}: {compare_text(a / rel, b / rel)}")
        if pngs:
            worst = [compare_png(a / r, b / r) for r in pngs]
            print(f"  {folder}/: {len(pngs)} PNGs differ; first {pngs[0].name}: {worst[0]}")
            maxes = [int(w.rsplit(" ", 1)[1]) for w in worst if w.startswith("pixels differ")]
            if maxes:
                print(f"  {folder}/: largest sample difference over those PNGs: {max(maxes)}")
    return not missing


def report_trees(args):
    """The informative part: every output file, byte-compared."""
    report_tree("synth drive (x86_64 vs aarch64 synth)", args.a / "drive", args.b / "drive")
    report_tree("run outputs (both on the x86_64 drive)", args.a / "run", args.b / "run")
    if (args.a / "overlays-decoded").is_dir() and (args.b / "overlays-decoded").is_dir():
        report_tree(
            "overlays.avi decoded (by the x86_64 binary)",
            args.a / "overlays-decoded" / "frames",
            args.b / "overlays-decoded" / "frames",
        )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path, help="x86_64 outputs (drive/, run/)")
    ap.add_argument("b", type=Path, help="aarch64 outputs (drive/, run/)")
    ap.add_argument("--tol-m", type=float, default=1e-6)
    ap.add_argument("--tol-rad", type=float, default=1e-6)
    ap.add_argument("--only-tum", action="store_true", help="compare the trajectories only")
    args = ap.parse_args()
    if not args.only_tum:
        report_trees(args)
    ok = True
    for name in ("intra.tum", "extra.tum"):
        fa, fb = args.a / "run" / name, args.b / "run" / name
        if not fa.is_file() or not fb.is_file():
            print(f"{name}: missing ({fa.is_file()}, {fb.is_file()})")
            ok = False
            continue
        good, msg = compare_tum(fa, fb, args.tol_m, args.tol_rad)
        print(msg)
        ok &= good
    print(f"trajectories: {'EQUAL within' if ok else 'NOT equal within'} {args.tol_m:g} m / {args.tol_rad:g} rad")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
