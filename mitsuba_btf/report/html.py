"""The report page: one static ``index.html`` with figures, tables and a BTF viewer.

Layout of ``OUT/``::

    index.html          the page (CSS inline; opens from file://, loads nothing external)
    assets/             copies of figures that lay outside OUT, PNG versions of EXR/TIFF/TGA
    viewer/viewer.js    the viewer script (see :mod:`mitsuba_btf.report.viewer_js`)
    viewer/btf-data.js  settings table and atlas sheets (see :mod:`mitsuba_btf.report.atlas`)
    viewer/atlas-*.png  the atlas sheets, for inspection

A *section* is a mapping::

    {"title": "Fig. 3 — inputs and recovered height",
     "text": "paragraphs, separated by blank lines",
     "images": [{"path": "figs/fig3.png", "caption": "..."}, "figs/other.png"],
     "table": {"columns": [...], "rows": [[...], ...], "caption": "..."}}

Every key but ``title`` is optional; ``tables`` (a list of tables) may stand
beside or instead of ``table``.  Relative image paths are relative to
``base_dir`` (default: ``OUT``).  A missing or unreadable image becomes a
visible note on the page (and a logged warning), never an error.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import html
import logging
import math
import numbers
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypedDict
from urllib.parse import quote

from ..directions import EQ8_BETA, EQ8_GAMMA, EQ8_M
from ..errors import InputError
from .atlas import DATA_JS, DEFAULT_BUDGET_PX, ViewerAtlas, build_atlas, write_atlas
from .style import CSS
from .viewer_js import VIEWER_JS

__all__ = ["write_report", "Section", "ImageItem", "Table", "render_page"]

log = logging.getLogger(__name__)

WEB_SUFFIXES = {".png", ".jpg", ".jpeg", ".gif", ".svg", ".webp", ".avif", ".bmp"}
CONVERT_SUFFIXES = {".exr", ".tif", ".tiff", ".tga"}
VIEWER_DIR = "viewer"
ASSETS_DIR = "assets"
SLIDERS = (("vt", "View", "θ", 0, 89), ("vp", "View", "φ", -180, 180),
           ("lt", "Light", "θ", 0, 89), ("lp", "Light", "φ", -180, 180))


class ImageItem(TypedDict, total=False):
    """One figure of a section: ``path`` (required) and ``caption``, ``alt``."""

    path: str | os.PathLike
    caption: str
    alt: str


class Table(TypedDict, total=False):
    """A table: ``columns`` (header cells), ``rows`` (lists of cells), ``caption``."""

    columns: Sequence[Any]
    rows: Sequence[Sequence[Any]]
    caption: str


class Section(TypedDict, total=False):
    """A report section (see the module doc)."""

    title: str
    text: str | Sequence[str]
    images: Sequence[ImageItem | str | os.PathLike]
    table: Table
    tables: Sequence[Table]


@dataclass
class Figure:
    """A figure as placed on the page."""

    number: int
    section_id: str
    section_title: str
    caption: str
    alt: str
    source: str
    href: str | None
    note: str | None


# -- small helpers -----------------------------------------------------------------

def _esc(x: Any) -> str:
    return html.escape(str(x), quote=True)


def format_cell(x: Any) -> tuple[str, bool]:
    """Text of a table cell and whether it is numeric (right-aligned).

    Floats get 5 significant digits (no exponent below 1e5), ``None`` and NaN
    an em dash; strings are shown as given.
    """
    if x is None:
        return "—", False
    if isinstance(x, bool):
        return ("yes" if x else "no"), False
    if isinstance(x, numbers.Integral):
        return str(int(x)), True
    if isinstance(x, numbers.Real):
        v = float(x)
        if math.isnan(v):
            return "—", True
        if math.isinf(v):
            return ("∞" if v > 0 else "−∞"), True
        if v != 0 and (abs(v) >= 1e5 or abs(v) < 1e-4):
            return (f"{v:.0f}" if abs(v) >= 1e5 else f"{v:.3e}"), True
        return f"{v:.5g}", True
    return str(x), False


def _paragraphs(text: str | Sequence[str] | None) -> str:
    if not text:
        return ""
    parts = [text] if isinstance(text, str) else list(text)
    paras = [p.strip() for t in parts for p in str(t).split("\n\n") if p.strip()]
    return "".join(f"<p>{_esc(p)}</p>\n" for p in paras)


def _atomic_write_text(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


# -- tables ------------------------------------------------------------------------

def _numeric_column(rows: list[list[Any]], j: int) -> bool:
    """True when every filled cell of column ``j`` is a number (its header is right-aligned too)."""
    cells = [r[j] for r in rows if j < len(r) and r[j] is not None]
    return bool(cells) and all(format_cell(x)[1] for x in cells)


def table_html(table: Mapping[str, Any], table_id: str | None = None) -> str:
    """A ``<table>`` from ``{"columns": [...], "rows": [[...], ...], "caption": ...}``.

    Raises
    ------
    ValueError
        A row has more cells than there are columns.
    """
    cols = list(table.get("columns") or [])
    rows = [list(r) for r in (table.get("rows") or [])]
    width = len(cols) or max((len(r) for r in rows), default=0)
    for k, r in enumerate(rows):
        if len(r) > width:
            raise ValueError(f"table row {k} has {len(r)} cells for {width} columns")
    id_attr = f' id="{_esc(table_id)}"' if table_id else ""
    out = [f'<div class="table-wrap"><table{id_attr}>']
    if table.get("caption"):
        out.append(f"<caption>{_esc(table['caption'])}</caption>")
    if cols:
        heads = [f'<th scope="col" class="num">{_esc(c)}</th>' if _numeric_column(rows, j)
                 else f'<th scope="col">{_esc(c)}</th>' for j, c in enumerate(cols)]
        out.append("<thead><tr>" + "".join(heads) + "</tr></thead>")
    out.append("<tbody>")
    for r in rows:
        cells = []
        for x in r + [None] * (width - len(r)):
            text, num = format_cell(x)
            cls = "num" if num else ("empty" if x is None else "")
            cells.append(f'<td class="{cls}">{_esc(text)}</td>' if cls else f"<td>{_esc(text)}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table></div>")
    return "\n".join(out) + "\n"


# -- images ------------------------------------------------------------------------

def _asset_name(src: Path, suffix: str) -> str:
    digest = hashlib.sha1(str(src.resolve()).encode()).hexdigest()[:8]
    return f"{src.stem}-{digest}{suffix}"


def _convert_to_png(src: Path, dst: Path) -> None:
    from ..io.images import read_image, write_png
    img = read_image(src)
    write_png(dst, img, linear=src.suffix.lower() == ".exr")


def place_image(path: str | os.PathLike, out_dir: Path, base_dir: Path) -> tuple[str | None, str | None]:
    """Make an image reachable from ``out_dir/index.html``.

    Files inside ``out_dir`` are referenced where they are; files outside are
    copied into ``out_dir/assets/``; EXR, TIFF and TGA (which browsers do not
    show) are converted to PNG there.

    Returns
    -------
    href : str or None
        URL relative to ``out_dir``; None when the image cannot be shown.
    note : str or None
        Why not, for the page.
    """
    src = Path(path)
    if not src.is_absolute():
        src = base_dir / src
    if not src.is_file():
        return None, f"Image not found: {path}"
    suffix = src.suffix.lower()
    out_res = out_dir.resolve()
    try:
        if suffix in CONVERT_SUFFIXES:
            dst = out_dir / ASSETS_DIR / _asset_name(src, ".png")
            dst.parent.mkdir(parents=True, exist_ok=True)
            _convert_to_png(src, dst)
        elif suffix in WEB_SUFFIXES:
            if src.resolve().is_relative_to(out_res):
                dst = src
            else:
                dst = out_dir / ASSETS_DIR / _asset_name(src, suffix)
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(src, dst)
        else:
            return None, f"Cannot show {suffix or 'extensionless'} image: {path}"
    except (InputError, OSError, ValueError) as e:
        return None, f"Cannot show image {path}: {e}"
    return quote(dst.resolve().relative_to(out_res).as_posix()), None


def _image_items(images: Sequence[Any] | None) -> list[dict]:
    items = []
    for it in images or []:
        if isinstance(it, Mapping):
            if "path" not in it:
                raise ValueError(f"image entry {dict(it)!r} lacks 'path'")
            items.append(dict(it))
        else:
            items.append({"path": it})
    return items


def figure_html(fig: Figure) -> str:
    """A ``<figure>`` with its caption, or a visible note when the image is missing."""
    cap = f'<span class="fig-no">Figure {fig.number}.</span> {_esc(fig.caption)}'
    if fig.href is None:
        body = f'<div class="missing" role="note">{_esc(fig.note)}</div>'
    else:
        body = (f'<a href="{_esc(fig.href)}"><img src="{_esc(fig.href)}" alt="{_esc(fig.alt)}" '
                f'loading="lazy"></a>')
    return f'<figure id="fig-{fig.number}">{body}<figcaption>{cap}</figcaption></figure>\n'


# -- sections ----------------------------------------------------------------------

def _section_tables(sec: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    tables = list(sec.get("tables") or [])
    if sec.get("table"):
        tables.insert(0, sec["table"])
    return tables


def section_html(number: int, sec: Mapping[str, Any], figures: list[Figure], out_dir: Path,
                 base_dir: Path) -> tuple[str, str]:
    """HTML of one section and its id; its figures are appended to ``figures``."""
    if not isinstance(sec, Mapping) or not sec.get("title"):
        raise ValueError(f"section {number} must be a mapping with a 'title'")
    sid = f"sec-{number}"
    title = str(sec["title"])
    out = [f'<section class="card" id="{sid}">', f"<h2>{number}. {_esc(title)}</h2>",
           _paragraphs(sec.get("text"))]
    figs = []
    for it in _image_items(sec.get("images")):
        href, note = place_image(it["path"], out_dir, base_dir)
        if note:
            log.warning("report: %s", note)
        caption = str(it.get("caption") or Path(str(it["path"])).name)
        fig = Figure(len(figures) + 1, sid, title, caption, str(it.get("alt") or caption),
                     str(it["path"]), href, note)
        figures.append(fig)
        figs.append(figure_html(fig))
    if figs:
        out.append('<div class="grid">\n' + "".join(figs) + "</div>")
    out.extend(table_html(t) for t in _section_tables(sec))
    out.append("</section>")
    return "\n".join(out) + "\n", sid


def figures_table_html(figures: list[Figure]) -> str:
    """The list of figures: number, caption, section, file (or its problem)."""
    rows = []
    for f in figures:
        state = (f'<a href="{_esc(f.href)}"><code>{_esc(f.source)}</code></a>' if f.href
                 else f'<span class="status-missing">missing</span> <code>{_esc(f.source)}</code>')
        rows.append(f'<tr><td class="num"><a href="#fig-{f.number}">{f.number}</a></td>'
                    f"<td>{_esc(f.caption)}</td><td><a href=\"#{f.section_id}\">{_esc(f.section_title)}</a></td>"
                    f"<td>{state}</td></tr>")
    if not rows:
        return "<p>No figures.</p>\n"
    return ('<div class="table-wrap"><table id="figure-list"><thead><tr><th class="num">Figure</th>'
            "<th>Caption</th><th>Section</th><th>File</th></tr></thead><tbody>\n"
            + "\n".join(rows) + "\n</tbody></table></div>\n")


def _toc_html(entries: list[tuple[str, str]]) -> str:
    items = "".join(f'<li><a href="#{_esc(i)}">{_esc(t)}</a></li>' for i, t in entries)
    return f'<nav class="toc card" aria-label="Contents"><h2>Contents</h2><ul>{items}</ul></nav>\n'


# -- viewer ------------------------------------------------------------------------

def _slider_html(key: str, symbol: str, lo: float, hi: float, value: float, group: str) -> str:
    v = f"{value:.6g}"
    return (f'<div class="slider"><label for="btf-{key}">{symbol}</label>'
            f'<input type="range" id="btf-{key}" min="{lo}" max="{hi}" step="any" value="{v}">'
            f'<input type="number" id="btf-{key}-num" min="{lo}" max="{hi}" step="any" value="{v}" '
            f'aria-label="{group.lower()} {symbol} in degrees"></div>')


def _meta_rows(meta: Mapping[str, Any], limit: int = 12) -> list[list[Any]]:
    rows = []
    for k, v in meta.items():
        if isinstance(v, (str, numbers.Real, bool)) or v is None:
            s = v if not isinstance(v, str) or len(v) <= 120 else v[:117] + "…"
            rows.append([f"meta: {k}", s])
        if len(rows) >= limit:
            break
    return rows


def viewer_html(number: int, atlas: ViewerAtlas | None, btf_label: str, error: str | None,
                m: int, beta: float, gamma: float) -> str:
    """The viewer section: canvas, four sliders, neighbour thumbnails, weights, direction map."""
    head = [f'<section class="card" id="viewer"><h2>{number}. BTF viewer</h2>']
    if atlas is None:
        head.append(f'<div class="missing" role="note">BTF viewer unavailable: {_esc(error)}</div></section>')
        return "\n".join(head) + "\n"
    m_eff = min(max(int(m), 1), len(atlas))
    head.append(
        f"<p>Move the sliders to choose a view and a light direction (degrees; θ from the surface normal, "
        f"φ from +x toward +y). The image is the Eq. 8 blend of the {m_eff} stored images nearest by the "
        f"Eq. 6 distance (β = {beta:g}, azimuths wrapped), with weights exp(−γ d) normalised over them "
        f"(γ = {gamma:g} per radian), blended in linear light. All images share one exposure "
        f"({atlas.exposure:.4g}).</p>")
    s0 = atlas.settings[0]
    groups = []
    for group in ("View", "Light"):
        sl = [_slider_html(k, sym, lo, hi, float(s0[i]), group)
              for i, (k, g, sym, lo, hi) in enumerate(SLIDERS) if g == group]
        groups.append(f"<fieldset><legend>{group}</legend>{''.join(sl)}</fieldset>")
    h, w = atlas.tile
    H, W, C = atlas.source_shape
    info = [["BTF", btf_label], ["stored settings shown", f"{len(atlas)} of {len(atlas) + len(atlas.skipped)}"],
            ["image size", f"{W} × {H} × {C}"], ["viewer tile size", f"{w} × {h}"],
            ["atlas sheets", len(atlas.sheets)], ["exposure", atlas.exposure],
            ["neighbours M", m_eff], ["γ (per radian)", gamma], ["β", beta]] + _meta_rows(atlas.meta)
    body = f"""<div id="btf-viewer" class="viewer">
<div class="viewer-main">
<div class="viewer-image"><canvas id="btf-canvas" width="{w}" height="{h}" role="img"
 aria-label="Blended BTF image for the slider setting"></canvas></div>
<div class="viewer-controls">
{''.join(groups)}
<button type="button" id="btf-snap">Snap to nearest stored setting</button>
<p class="btf-status" role="status">The viewer needs JavaScript.</p>
</div>
</div>
<h3>Nearest stored settings</h3>
<div id="btf-neighbours" class="thumbs"></div>
<div class="table-wrap"><table id="btf-weights"><thead><tr><th class="num">rank</th><th class="num">setting</th>
<th class="num">view θ, φ</th><th class="num">light θ, φ</th><th class="num">distance (rad)</th>
<th class="num">weight</th><th></th></tr></thead><tbody></tbody></table></div>
<h3>Directions</h3>
<canvas id="btf-map" width="520" height="270" role="img"
 aria-label="Stored view and light directions, the nearest settings and the slider setting"></canvas>
<p class="btf-status">Stored directions (dots; θ radial, 30° rings; φ from +x, counter-clockwise),
the nearest settings (coloured, sized by weight) and the slider setting (ring).</p>
<h3>About this BTF</h3>
{table_html({"rows": info}).replace("<table>", '<table class="kv">', 1)}</div>
<noscript><div class="missing">The BTF viewer needs JavaScript.</div></noscript>
</section>
"""
    return "\n".join(head) + "\n" + body


def _prepare_viewer(out_dir: Path, btf_path: str | os.PathLike, m: int, beta: float, gamma: float,
                    max_px: int, budget_px: int, exposure: float | None) -> tuple[ViewerAtlas | None, str | None]:
    try:
        atlas = build_atlas(btf_path, max_px=max_px, budget_px=budget_px, exposure=exposure)
    except InputError as e:
        log.warning("report: BTF viewer left out: %s", e)
        return None, str(e)
    vdir = out_dir / VIEWER_DIR
    write_atlas(atlas, vdir, m=m, beta=beta, gamma=gamma)
    (vdir / "viewer.js").write_text(VIEWER_JS, encoding="utf-8")
    return atlas, None


# -- page --------------------------------------------------------------------------

def render_page(title: str, body: str, scripts: Sequence[str] = (), intro: str | None = None) -> str:
    """The whole HTML document around ``body``."""
    when = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    tags = "".join(f'<script src="{_esc(s)}"></script>\n' for s in scripts)
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta name="generator" content="mitsuba_btf.report">
<title>{_esc(title)}</title>
<style>{CSS}</style>
</head>
<body>
<div class="page">
<header class="page-head"><h1>{_esc(title)}</h1>
<p class="subtitle">Generated {when} by mitsuba_btf.report</p>
{f'<div class="intro">{_paragraphs(intro)}</div>' if intro else ''}</header>
<main>
{body}</main>
<footer>Static page: no server and no network needed; open <code>index.html</code> directly.</footer>
</div>
{tags}</body>
</html>
"""


def write_report(out_dir: str | os.PathLike, sections: Sequence[Mapping[str, Any]],
                 btf_path: str | os.PathLike | None = None, viewer_m: int = EQ8_M, viewer_gamma: float = EQ8_GAMMA,
                 title: str = "BTF synthesis report", *, viewer_beta: float = EQ8_BETA,
                 viewer_max_px: int = 128, viewer_budget_px: int = DEFAULT_BUDGET_PX,
                 viewer_exposure: float | None = None, intro: str | None = None,
                 base_dir: str | os.PathLike | None = None) -> Path:
    """Write the report ``out_dir/index.html`` (see the module doc for the layout).

    Parameters
    ----------
    out_dir : path-like
        Created if needed.
    sections : sequence of mappings
        The sections, in order (see :class:`Section`).
    btf_path : path-like, optional
        A BTF folder; adds the interactive viewer section.  A BTF that cannot
        be read gives a visible note instead.
    viewer_m : int
        Neighbours blended by the viewer (Eq. 8's M).
    viewer_gamma : float
        Eq. 8's γ, per radian.
    title : str
        Page title.
    viewer_beta : float
        Eq. 6's β (weight of the light difference).
    viewer_max_px, viewer_budget_px : int
        Longest side of one viewer tile; pixels of all tiles (see :func:`~.atlas.build_atlas`).
    viewer_exposure : float, optional
        Common exposure of the viewer's images (default: 99th percentile → 0.9).
    intro : str, optional
        Paragraphs under the title.
    base_dir : path-like, optional
        Folder that relative image paths are relative to (default: ``out_dir``).

    Returns
    -------
    Path
        ``out_dir/index.html``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    base = Path(base_dir) if base_dir is not None else out_dir
    figures: list[Figure] = []
    parts, toc = [], []
    for k, sec in enumerate(sections, start=1):
        text, sid = section_html(k, sec, figures, out_dir, base)
        parts.append(text)
        toc.append((sid, f"{k}. {sec['title']}"))
    scripts: list[str] = []
    if btf_path is not None:
        n = len(parts) + 1
        atlas, error = _prepare_viewer(out_dir, btf_path, viewer_m, viewer_beta, viewer_gamma,
                                       viewer_max_px, viewer_budget_px, viewer_exposure)
        parts.append(viewer_html(n, atlas, str(btf_path), error, viewer_m, viewer_beta, viewer_gamma))
        toc.append(("viewer", f"{n}. BTF viewer"))
        if atlas is not None:
            scripts = [f"{VIEWER_DIR}/{DATA_JS}", f"{VIEWER_DIR}/viewer.js"]
    parts.append(f'<section class="card" id="figures"><h2>List of figures</h2>\n'
                 f"{figures_table_html(figures)}</section>\n")
    toc.append(("figures", "List of figures"))
    page = render_page(title, _toc_html(toc) + "".join(parts), scripts, intro)
    index = out_dir / "index.html"
    _atomic_write_text(index, page)
    return index
