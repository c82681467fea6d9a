"""reports/tables.pdf from reports/tables.tex, when a LaTeX engine is installed (optional)."""
from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

from deepfepe.io import atomic_path

ENGINES = ("pdflatex", "lualatex", "xelatex")


def latex_engine() -> str | None:
    """The first LaTeX engine on PATH, or None."""
    return next((e for e in ENGINES if shutil.which(e)), None)


def build_pdf(tex: str | Path, pdf: str | Path, timeout_s: float = 120.0) -> str:
    """Compile the standalone document ``tex`` into ``pdf`` (atomically) in a scratch directory.

    Returns:
        a one-line message: what was written, or why nothing was (no engine; compile error with the log's tail).
    """
    engine = latex_engine()
    if engine is None:
        return f"no LaTeX engine ({', '.join(ENGINES)}) on PATH: {pdf} not built"
    with tempfile.TemporaryDirectory() as d:
        src = Path(d) / "tables.tex"
        shutil.copyfile(tex, src)
        r = subprocess.run([engine, "-interaction=nonstopmode", "-halt-on-error", src.name], cwd=d,
                           capture_output=True, text=True, timeout=timeout_s)
        out = Path(d) / "tables.pdf"
        if r.returncode != 0 or not out.is_file():
            tail = " | ".join(r.stdout.strip().splitlines()[-5:])
            return f"{engine} failed on {tex}: {pdf} not built ({tail})"
        with atomic_path(pdf, suffix=".pdf") as tmp:
            shutil.copyfile(out, tmp)
    return f"wrote {pdf} ({engine})"
