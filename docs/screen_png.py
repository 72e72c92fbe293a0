"""Draw a terminal screen captured by `tmux capture-pane -p -e` (text with SGR colour escapes) as a
PNG, in DejaVu Sans Mono: docs/pictures.sh's picture of `tactilectl top`. Needs Pillow.

    python3 docs/screen_png.py SCREEN.txt OUT.png
"""
import re
import sys

from PIL import Image, ImageDraw, ImageFont

FONT = "/usr/share/fonts/truetype/dejavu/DejaVuSansMono.ttf"
BG, FG = (30, 30, 30), (230, 230, 230)
# The 16 ANSI colours (xterm's), then the 256-colour cube and greys.
BASIC = [(0, 0, 0), (205, 49, 49), (13, 188, 121), (229, 229, 16), (36, 114, 200),
         (188, 63, 188), (17, 168, 205), (229, 229, 229), (102, 102, 102), (241, 76, 76),
         (35, 209, 139), (245, 245, 67), (59, 142, 234), (214, 112, 214), (41, 184, 219),
         (255, 255, 255)]


def colour256(n):
    if n < 16:
        return BASIC[n]
    if n < 232:
        n -= 16
        return tuple(55 + 40 * c if c else 0 for c in (n // 36, n // 6 % 6, n % 6))
    g = 8 + 10 * (n - 232)
    return (g, g, g)


def cells(line):
    """(char, fg, bg, bold) per cell of one captured line."""
    fg, bg, bold, out = None, None, False, []
    for part in re.split(r"(\x1b\[[0-9;]*m)", line):
        if part.startswith("\x1b["):
            codes = [int(c) if c else 0 for c in part[2:-1].split(";")]
            i = 0
            while i < len(codes):
                c = codes[i]
                if c == 0:
                    fg, bg, bold = None, None, False
                elif c == 1:
                    bold = True
                elif c == 22:
                    bold = False
                elif 30 <= c <= 37:
                    fg = BASIC[c - 30]
                elif 90 <= c <= 97:
                    fg = BASIC[c - 90 + 8]
                elif 40 <= c <= 47:
                    bg = BASIC[c - 40]
                elif 100 <= c <= 107:
                    bg = BASIC[c - 100 + 8]
                elif c == 39:
                    fg = None
                elif c == 49:
                    bg = None
                elif c in (38, 48) and i + 2 < len(codes) and codes[i + 1] == 5:
                    if c == 38:
                        fg = colour256(codes[i + 2])
                    else:
                        bg = colour256(codes[i + 2])
                    i += 2
                i += 1
        else:
            out.extend((ch, fg, bg, bold) for ch in part)
    return out


def main(src, dst):
    lines = [cells(l) for l in open(src, encoding="utf-8").read().rstrip("\n").split("\n")]
    font = ImageFont.truetype(FONT, 15)
    w = round(font.getlength("M"))
    h = 19
    cols = max(len(l) for l in lines)
    pad = 12
    img = Image.new("RGB", (cols * w + 2 * pad, len(lines) * h + 2 * pad), BG)
    d = ImageDraw.Draw(img)
    for y, line in enumerate(lines):
        for x, (ch, fg, bg, bold) in enumerate(line):
            x0, y0 = pad + x * w, pad + y * h
            if bg:
                d.rectangle([x0, y0, x0 + w - 1, y0 + h - 1], fill=bg)
            if ch.strip():
                d.text((x0, y0 + 1), ch, font=font, fill=fg or FG)
    img.save(dst)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
