"""The report page's stylesheet (inlined into ``index.html``)."""

CSS = """
:root {
  --bg: #f6f7f9; --fg: #1f2328; --muted: #656d76; --card: #ffffff; --border: #d8dee4;
  --accent: #2563eb; --accent-soft: #dbe6fd; --warn-bg: #fff4e5; --warn-fg: #8a4b00;
  --zebra: #f6f8fa; --mono: ui-monospace, SFMono-Regular, Menlo, Consolas, monospace;
}
@media (prefers-color-scheme: dark) {
  :root {
    --bg: #0d1117; --fg: #e6edf3; --muted: #8d96a0; --card: #161b22; --border: #30363d;
    --accent: #6ea8fe; --accent-soft: #1f2d4a; --warn-bg: #3b2a10; --warn-fg: #f0b45a; --zebra: #1b2129;
  }
}
* { box-sizing: border-box; }
html { scroll-behavior: smooth; }
body {
  margin: 0; background: var(--bg); color: var(--fg);
  font: 16px/1.55 system-ui, -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, sans-serif;
}
a { color: var(--accent); text-decoration: none; }
a:hover { text-decoration: underline; }
code { font-family: var(--mono); font-size: 0.9em; }
.page { max-width: 1180px; margin: 0 auto; padding: 0 20px 48px; }
header.page-head { padding: 36px 0 12px; }
header.page-head h1 { margin: 0 0 4px; font-size: 2rem; letter-spacing: -0.01em; }
.subtitle { color: var(--muted); margin: 0; }
.intro { max-width: 75ch; }
.card {
  background: var(--card); border: 1px solid var(--border); border-radius: 10px;
  padding: 20px 24px 24px; margin: 20px 0;
}
.card h2 { margin: 0 0 10px; font-size: 1.35rem; }
.card h3 { margin: 22px 0 8px; font-size: 1.05rem; }
.card p { max-width: 80ch; }
nav.toc ul { margin: 0; padding: 0; list-style: none; columns: 2 280px; }
nav.toc li { margin: 2px 0; }
.grid {
  display: grid; gap: 16px; margin: 16px 0;
  grid-template-columns: repeat(auto-fill, minmax(240px, 1fr));
}
figure { margin: 0; }
.grid figure {
  border: 1px solid var(--border); border-radius: 8px; overflow: hidden; background: var(--bg);
  display: flex; flex-direction: column;
}
.grid figure img { display: block; width: 100%; height: auto; background: #000; }
figcaption { padding: 8px 10px; font-size: 0.9rem; color: var(--muted); }
.fig-no { font-weight: 600; color: var(--fg); }
.missing {
  display: flex; align-items: center; justify-content: center; min-height: 140px; padding: 12px;
  background: var(--warn-bg); color: var(--warn-fg); font-size: 0.9rem; text-align: center;
  overflow-wrap: anywhere;
}
.table-wrap { overflow-x: auto; margin: 12px 0; }
table { border-collapse: collapse; font-size: 0.92rem; min-width: 50%; }
caption { caption-side: top; text-align: left; color: var(--muted); padding: 0 0 6px; }
th, td { padding: 6px 12px; border-bottom: 1px solid var(--border); text-align: left; vertical-align: top; }
thead th { border-bottom: 2px solid var(--border); white-space: nowrap; }
tbody tr:nth-child(even) { background: var(--zebra); }
td.num, th.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
td.empty { color: var(--muted); }
.status-missing { color: var(--warn-fg); font-weight: 600; }
.viewer-main { display: grid; grid-template-columns: minmax(240px, 420px) 1fr; gap: 24px; align-items: start; }
@media (max-width: 760px) { .viewer-main { grid-template-columns: 1fr; } }
#btf-canvas {
  width: 100%; height: auto; display: block; border-radius: 8px; border: 1px solid var(--border);
  image-rendering: pixelated; background: #000;
}
fieldset { border: 1px solid var(--border); border-radius: 8px; margin: 0 0 12px; padding: 8px 14px 10px; }
legend { padding: 0 6px; font-weight: 600; }
.slider { display: grid; grid-template-columns: 2.4em 1fr 6.5em; gap: 10px; align-items: center; margin: 6px 0; }
.slider input[type=range] { width: 100%; accent-color: var(--accent); }
.slider input[type=number] {
  width: 100%; font: inherit; font-variant-numeric: tabular-nums; padding: 2px 6px;
  border: 1px solid var(--border); border-radius: 6px; background: var(--bg); color: var(--fg);
}
button {
  font: inherit; padding: 6px 14px; border-radius: 6px; border: 1px solid var(--accent);
  background: var(--accent-soft); color: var(--fg); cursor: pointer;
}
.btf-status { color: var(--muted); font-size: 0.9rem; }
.btf-status.error { color: var(--warn-fg); font-weight: 600; }
.thumbs { display: flex; flex-wrap: wrap; gap: 12px; }
.thumbs figure { width: 120px; }
.thumbs canvas {
  width: 120px; height: auto; display: block; border-radius: 6px; border: 1px solid var(--border);
  image-rendering: pixelated;
}
.thumbs figcaption { padding: 4px 0; font-size: 0.8rem; font-family: var(--mono); }
.bar { display: inline-block; height: 0.7em; min-width: 1px; background: var(--accent); border-radius: 2px; }
#btf-weights td:last-child { width: 140px; }
#btf-map { width: 100%; max-width: 520px; height: auto; display: block; margin-top: 8px; }
.kv th { font-weight: 500; color: var(--muted); white-space: nowrap; }
footer { color: var(--muted); font-size: 0.85rem; padding-top: 8px; }
"""
