"""The HTML of the reports: one self-contained page (style, figures embedded as base64 PNGs,
numbered captions, tables, collapsed blocks).
"""

from __future__ import annotations

import base64
import html
import math
from typing import Any

import numpy as np
import pandas as pd

from analysis.report.figures import Rendered
from analysis.report.format import sig


def _cell(v: Any) -> str:
    if isinstance(v, bool | np.bool_):
        return "yes" if v else ""
    if isinstance(v, float | np.floating):
        return sig(v)
    return html.escape(str(v))


def table_html(df: pd.DataFrame, fmt: str | None = None) -> str:
    """An HTML table; floats to 4 significant figures unless ``fmt`` is given."""
    if fmt is not None:
        df = df.map(lambda v: fmt.format(v) if isinstance(v, float) and math.isfinite(v)
                    else v)
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in df.columns)
    body = "".join("<tr>" + "".join(f"<td>{_cell(v)}</td>" for v in row) + "</tr>"
                   for row in df.itertuples(index=False))
    return f"<table class='t'><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


CSS = """body{font-family:system-ui,sans-serif;max-width:1000px;margin:2em auto;color:#222;
line-height:1.4}h1{font-size:1.5em}h2{font-size:1.15em;border-bottom:1px solid #ccc;
margin-top:1.6em}table.t{border-collapse:collapse;font-size:.8em;margin:.5em 0}
table.t td,table.t th{padding:2px 7px;border-bottom:1px solid #eee;text-align:right;
vertical-align:top}table.t th{border-bottom:1px solid #999;background:#f6f6f6}
table.t td:first-child,table.t th:first-child{text-align:left}
figure{margin:1em 0}figcaption{font-size:.85em;color:#444;max-width:860px}
img{max-width:100%}.warn{color:#a40;font-weight:bold}.note{color:#555;font-size:.88em}
.summary{background:#f4f7fb;padding:.6em 1em;border-left:4px solid #48c}"""


def html_page(title: str, sections: list[tuple[str, str]]) -> str:
    """A self-contained HTML page from ``(heading, html body)`` sections."""
    body = "".join(f"<h2>{html.escape(h)}</h2>\n{b}\n" for h, b in sections)
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
            f"</title><style>{CSS}</style></head><body><h1>{html.escape(title)}</h1>\n{body}"
            "</body></html>\n")


def img(png: bytes, alt: str) -> str:
    """An ``<img>`` with the PNG embedded as base64."""
    return (f"<img alt='{html.escape(alt)}' "
            f"src='data:image/png;base64,{base64.b64encode(png).decode()}'>")


class Figures:
    """Numbers the figures of a report and wraps each with its caption."""

    def __init__(self) -> None:
        self.n = 0

    def __call__(self, figure: Rendered, caption: str) -> str:
        """``<figure>`` with the embedded PNG and "Figure N. caption"."""
        self.n += 1
        return (f"<figure>{img(figure.png, caption)}<figcaption><b>Figure {self.n}.</b> {caption}"
                "</figcaption></figure>")


def details(summary: str, body: str) -> str:
    """A collapsed block (long tables)."""
    return f"<details><summary>{html.escape(summary)}</summary>{body}</details>"
