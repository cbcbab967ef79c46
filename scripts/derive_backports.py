"""Print a deb822 apt entry for bookworm-backports, derived from the
machine's existing Debian entry (its URI and signing key), so that no mirror
host name is ever written by this project."""
import pathlib
import re
import sys


def deb822_entries(text: str):
    for stanza in re.split(r"\n\s*\n", text):
        fields = {}
        for line in stanza.splitlines():
            if line.startswith("#") or ":" not in line:
                continue
            key, _, value = line.partition(":")
            fields[key.strip()] = value.strip()
        if fields:
            yield fields


def one_line_entries(text: str):
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 4 and parts[0] == "deb":
            opts = ""
            if parts[1].startswith("["):
                opts = parts[1]
                parts = [parts[0]] + parts[2:]
            signed = re.search(r"signed-by=([^\s\]]+)", opts)
            yield {"URIs": parts[1], "Suites": parts[2], "Components": " ".join(parts[3:]),
                   "Signed-By": signed.group(1) if signed else ""}


def main() -> int:
    entries = []
    sources = pathlib.Path("/etc/apt")
    for path in sorted(sources.glob("sources.list.d/*.sources")):
        entries += deb822_entries(path.read_text())
    for path in [sources / "sources.list", *sorted(sources.glob("sources.list.d/*.list"))]:
        if path.exists():
            entries += one_line_entries(path.read_text())
    for e in entries:
        if "bookworm" in e.get("Suites", "").split() and e.get("Types", "deb").split()[0] == "deb":
            out = ["Types: deb", f"URIs: {e['URIs']}", "Suites: bookworm-backports",
                   "Components: main"]
            if e.get("Signed-By"):
                out.append(f"Signed-By: {e['Signed-By']}")
            print("\n".join(out))
            return 0
    return 1


if __name__ == "__main__":
    sys.exit(main())
