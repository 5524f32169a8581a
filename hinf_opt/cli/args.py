"""Argument types and help texts that the ``hinf-opt`` sub-commands share (`cli`, `cli.tune`)."""

from __future__ import annotations

import argparse

CASE_HELP = ("case NAME (a shipped case: see `hinf-opt cases`) or PATH of a model file (a "
             "path ends in .json or contains a '/'; a NAME is never looked up in the working "
             "directory)")


def name_arg(text: str) -> str:
    """A variant name (not blank)."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"expected a variant name, got {text!r}")
    return text
