"""A rich renderable as a PNG, drawn cell by cell with Pillow: a dashboard screenshot without a screen."""

from __future__ import annotations

import pathlib

import matplotlib
from PIL import Image, ImageDraw, ImageFont
from rich.console import Console

WIDTH_CHARS = 132
FONT_PX = 15
BACKGROUND = (24, 24, 28)
FOREGROUND = (220, 220, 220)


def _font(bold: bool) -> ImageFont.FreeTypeFont:
    name = "DejaVuSansMono-Bold.ttf" if bold else "DejaVuSansMono.ttf"  # ships with matplotlib
    return ImageFont.truetype(str(pathlib.Path(matplotlib.get_data_path()) / "fonts" / "ttf" / name), FONT_PX)


def save_png(renderable, path: pathlib.Path, width_chars: int = WIDTH_CHARS) -> pathlib.Path:
    console = Console(width=width_chars, color_system="truecolor", force_terminal=True, record=False)
    lines = console.render_lines(renderable, console.options.update(width=width_chars), pad=True)
    regular, bold = _font(False), _font(True)
    cell_w = int(round(regular.getlength("M")))
    cell_h = int(FONT_PX * 1.35)
    img = Image.new("RGB", (cell_w * width_chars + 16, cell_h * len(lines) + 16), BACKGROUND)
    draw = ImageDraw.Draw(img)
    for row, line in enumerate(lines):
        col = 0
        for seg in line:
            style = seg.style
            fg = FOREGROUND
            if style is not None and style.color is not None:
                fg = tuple(style.color.get_truecolor())
            font = bold if style is not None and style.bold else regular
            for ch in seg.text:
                draw.text((8 + col * cell_w, 8 + row * cell_h), ch, font=font, fill=fg)
                col += 1
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path)
    return path
