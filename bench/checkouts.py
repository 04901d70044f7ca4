"""The code variants a before/after benchmark runs side by side: this checkout, and another
one given as --baseline, imported as `mrmap` through a symlink (its own children see it
first on PYTHONPATH)."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def code_variants(work: Path, baseline: Path | None) -> dict[str, tuple[Path, Path | None]]:
    """{"current": (ROOT, None)} and, with a baseline checkout, "baseline": (its folder, the
    folder under `work` to put on PYTHONPATH so that `import mrmap` finds it)."""
    variants: dict[str, tuple[Path, Path | None]] = {"current": (ROOT, None)}
    if baseline is not None:
        import_dir = work / "baseline-import"
        import_dir.mkdir()
        (import_dir / "mrmap").symlink_to(baseline.resolve())
        variants["baseline"] = (baseline.resolve(), import_dir)
    return variants
