"""Rich display in Jupyter: a titled table of facts and a small inline figure."""

from __future__ import annotations

import html
import io


def figure_svg(fig) -> str:
    """``fig`` as inline SVG text; the figure is closed."""
    import matplotlib.pyplot as plt

    buffer = io.StringIO()
    try:
        fig.savefig(buffer, format="svg", bbox_inches="tight")
    finally:
        plt.close(fig)
    text = buffer.getvalue()
    return text[text.index("<svg") :]  # without the XML prologue


def html_card(title: str, rows: list[tuple[str, object]], figure=None) -> str:
    """A ``<div>`` with ``title``, a two-column table of ``rows`` (label, value) and,
    beside it, ``figure`` (a matplotlib figure, drawn small and closed) when given."""
    cells = "".join(
        f"<tr><th style='text-align:left;padding-right:1em'>{html.escape(str(k))}</th>"
        f"<td style='text-align:left'>{html.escape(str(v))}</td></tr>"
        for k, v in rows
    )
    table = f"<table>{cells}</table>"
    picture = "" if figure is None else f"<div style='max-width:420px'>{figure_svg(figure)}</div>"
    return (
        f"<div><strong>{html.escape(title)}</strong>"
        f"<div style='display:flex;gap:1.5em;align-items:flex-start'>"
        f"<div>{table}</div>{picture}</div></div>"
    )


def number(value, unit: str = "", digits: int = 4) -> str:
    """``value`` with ``digits`` significant digits and its unit; "n/a" for ``None``."""
    if value is None:
        return "n/a"
    text = f"{float(value):.{digits}g}"
    return f"{text} {unit}".rstrip()
