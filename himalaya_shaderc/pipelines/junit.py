"""JUnit XML for CI: one testcase per pipeline, valid XML 1.0 whatever a
name or message holds."""
from __future__ import annotations

import re
from html import escape as _html_escape
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .report import CheckReport


def junit_report(report: CheckReport) -> str:
    """The JUnit XML report of ``report``: failed pipelines are failures,
    unsupported and skipped ones are skipped."""
    fails = report.count("failed")
    skips = report.count("unsupported") + report.count("skipped")
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<testsuite name="himalaya-shaderc pipelines" tests="{len(report.results)}" failures="{fails}" '
             f'skipped="{skips}" errors="0" time="{report.seconds:.3f}">']
    for r in report.results:
        lines.append(f'  <testcase classname="{escape(r.kind)}" name="{escape(r.name)}" time="{r.seconds:.3f}">')
        text = "\n".join((m.get("vuid", "") + " " + m["message"]).strip() for m in r.messages)
        if r.status == "failed":
            lines.append(f'    <failure message="{escape(r.reason or "failed")}">{escape(text)}</failure>')
        elif r.status in ("unsupported", "skipped"):
            lines.append(f'    <skipped message="{escape(r.reason or r.status)}"/>')
        lines.append("  </testcase>")
    lines.append("</testsuite>")
    return "\n".join(lines) + "\n"


# Characters XML 1.0 cannot hold at all, even escaped: written as \uXXXX instead.
_NOT_XML = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def escape(text: str) -> str:
    """``text`` as XML 1.0 character data or attribute value."""
    return _html_escape(_NOT_XML.sub(lambda m: f"\\u{ord(m.group()):04x}", text))


def junit_error(file: Path | str, message: str) -> str:
    """A JUnit XML report for a description that could not be checked at
    all (exit 2): one failed testcase."""
    name = escape(str(file))
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<testsuite name="himalaya-shaderc pipelines" tests="1" failures="1" skipped="0" errors="0" time="0.000">\n'
            f'  <testcase classname="description" name="{name}" time="0.000">\n'
            f'    <failure message="{escape(message)}">{escape(message)}</failure>\n'
            '  </testcase>\n</testsuite>\n')
