#!/usr/bin/env python3
"""Checks a headless-Chromium screenshot of the web viewer shows the scene.

Usage: check_screenshot.py SHOT.png WIDTH HEIGHT [--bottom-panel PX]
                           [--min-yellow N] [--min-green N] [--min-red N] [--min-blue N]

Fails (exit 1) unless the PNG has that size, is not one uniform colour, and
its 3D view (the canvas right of the side panel, above the details panel of
a selected query, PX high) has enough pixels that are not the renderer's
background, in enough distinct colours (label colours of points,
red/green/yellow trails) - a blank canvas, an egui error message or a page
that never loaded all fail. With --min-yellow / --min-green it also needs
that many pixels of the database trail's yellow and the ground truth's
green (gucr_view::render::DATABASE_COLOUR, TRUTH_COLOUR; no label colour is
near either); with --min-red / --min-blue that many of the first and third
methods' colours (gucr_view::scene::METHOD_COLOURS). Standard library only
(zlib PNG decoding).
"""

import argparse
import struct
import zlib

BACKGROUND = (18, 20, 26)  # gucr_view::render::BACKGROUND
BAR_PX = 30  # the page's file-picker bar (CSS pixels, device scale 1)
SIDE_PANEL_PX = 400  # the egui side panel is 380 px wide


def read_png(path):
    data = open(path, "rb").read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        raise SystemExit(f"{path}: not a PNG")
    pos, idat, header = 8, b"", None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
    width, height, depth, colour, _, _, interlace = header
    if depth != 8 or colour not in (2, 6) or interlace:
        raise SystemExit(f"{path}: unsupported PNG (depth {depth}, colour {colour})")
    bpp = 3 if colour == 2 else 4
    raw, stride = zlib.decompress(idat), width * bpp
    rows, prev = [], bytearray(stride)
    for y in range(height):
        f, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1 : (y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b, c = prev[i], prev[i - bpp] if i >= bpp else 0
            if f == 1:
                line[i] = (line[i] + a) & 255
            elif f == 2:
                line[i] = (line[i] + b) & 255
            elif f == 3:
                line[i] = (line[i] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        rows.append([tuple(line[x * bpp : x * bpp + 3]) for x in range(width)])
        prev = line
    return width, height, rows


def yellowish(p):
    # DATABASE_COLOUR (250, 220, 30), blended at marker and line edges.
    r, g, b = p
    return r > 170 and g > 150 and b < 100 and r - b > 110


def greenish(p):
    # TRUTH_COLOUR (40, 220, 60).
    r, g, b = p
    return g > 150 and r < 110 and b < 120 and g - r > 80


def reddish(p):
    # The first method, METHOD_COLOURS[0] (235, 30, 30).
    r, g, b = p
    return r > 190 and g < 80 and b < 80


def bluish(p):
    # The third method, METHOD_COLOURS[2] (40, 110, 250); instance label
    # colours have r >= 100, the cuboids' light blue g > 180.
    r, g, b = p
    return r < 80 and 70 < g < 150 and b > 210


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("shot")
    parser.add_argument("width", type=int)
    parser.add_argument("height", type=int)
    parser.add_argument("--bottom-panel", type=int, default=0)
    parser.add_argument("--min-yellow", type=int, default=0)
    parser.add_argument("--min-green", type=int, default=0)
    parser.add_argument("--min-red", type=int, default=0)
    parser.add_argument("--min-blue", type=int, default=0)
    args = parser.parse_args()
    path, want_w, want_h = args.shot, args.width, args.height
    width, height, rows = read_png(path)
    if (width, height) != (want_w, want_h):
        raise SystemExit(f"{path}: {width}x{height}, expected {want_w}x{want_h}")
    colours = {p for row in rows for p in row}
    if len(colours) < 2:
        raise SystemExit(f"{path}: one uniform colour {colours}: blank page")
    view = [p for row in rows[BAR_PX + 2 : height - args.bottom_panel] for p in row[SIDE_PANEL_PX:]]
    background = sum(p == BACKGROUND for p in view) / len(view)
    drawn = [p for p in view if p != BACKGROUND]
    distinct = len(set(drawn))
    yellow = sum(map(yellowish, drawn))
    green = sum(map(greenish, drawn))
    red = sum(map(reddish, drawn))
    blue = sum(map(bluish, drawn))
    print(
        f"{path}: {width}x{height}, {len(colours)} colours; 3D view: "
        f"{background:.1%} background, {len(drawn) / len(view):.1%} drawn in {distinct} colours; "
        f"{yellow} yellow (database trail), {green} green (ground truth), "
        f"{red} red (first method), {blue} blue (third method) pixels"
    )
    if background < 0.1:
        raise SystemExit("the 3D view is not showing: too little of the renderer's background")
    if len(drawn) / len(view) < 0.01 or distinct < 16:
        raise SystemExit("the 3D view shows no scene: too few drawn pixels or colours")
    if yellow < args.min_yellow:
        raise SystemExit(f"no database trail: {yellow} yellow pixels, expected {args.min_yellow}")
    if green < args.min_green:
        raise SystemExit(f"no ground truth: {green} green pixels, expected {args.min_green}")
    if red < args.min_red:
        raise SystemExit(f"no first method: {red} red pixels, expected {args.min_red}")
    if blue < args.min_blue:
        raise SystemExit(f"no third method: {blue} blue pixels, expected {args.min_blue}")


if __name__ == "__main__":
    main()
