#!/usr/bin/env python3
"""Thin shim: ``python cli.py ...`` is ``himalaya-shaderc ...``."""
from himalaya_shaderc.cli import run

if __name__ == "__main__":
    run()
