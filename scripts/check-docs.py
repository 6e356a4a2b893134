#!/usr/bin/env python3
"""The docs say what is true: every repository path and every `gucr`
subcommand that a Markdown file names must exist.

Checked, in every tracked Markdown file (or the files given):
* relative Markdown links `[text](path)` (resolved against the file's folder;
  URLs and `#anchors` are left alone);
* paths in inline code and code blocks whose first component is a tracked
  top-level entry of the repository (`crates/...`, `docs/...`, `Makefile`);
  a path that git ignores (`bench/data/...`) is an output, not checked;
  placeholders (`<name>`, `{a,b}`, `*`, `...`) are skipped;
* `gucr SUBCOMMAND [SUBSUBCOMMAND]` in inline code and code blocks, against
  the subcommands that `gucr --help` (and `gucr SUBCOMMAND --help`) list.

Usage: scripts/check-docs.py --gucr target/debug/gucr [FILE.md ...]
Exit status 1 with one line per problem (file:line: what) when any is found.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

FENCE = re.compile(r"^\s*(```|~~~)")
INLINE = re.compile(r"`([^`\n]+)`")
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
# `gucr` as a command: at the start of a span or line (after a prompt or
# environment assignments), after a path (`target/release/gucr`) or a shell
# operator; not in prose quoted in code (`update gucr or rebuild the map`).
COMMAND = re.compile(
    r"(?:^\s*(?:\$\s+)?(?:[A-Z_][A-Z0-9_]*=\S*\s+)*|/|(?:&&|\|\||[;|(])\s*)"
    r"gucr ((?:[a-z][a-z0-9-]*)(?: [a-z][a-z0-9-]*)?)"
)
PLACEHOLDER = re.compile(r"[<>{}*$…]|\.\.\.|\[|\]")
PATHLIKE = re.compile(r"^[A-Za-z0-9_.][A-Za-z0-9_./-]*$")


def git(*args: str) -> list[str]:
    out = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=True)
    return [l for l in out.stdout.splitlines() if l]


def top_level() -> set[str]:
    return {p.split("/", 1)[0] for p in git("ls-files")}


def ignored(path: str) -> bool:
    r = subprocess.run(["git", "check-ignore", "-q", "--no-index", path], cwd=REPO)
    return r.returncode == 0


class Commands:
    """The subcommand tree of the gucr binary, read from its --help."""

    def __init__(self, binary: Path) -> None:
        self.binary = binary

    @lru_cache(maxsize=None)
    def sub(self, *path: str) -> frozenset[str]:
        out = subprocess.run(
            [str(self.binary), *path, "--help"], capture_output=True, text=True, check=False
        ).stdout
        names: set[str] = set()
        in_commands = False
        for line in out.splitlines():
            if line.strip() == "Commands:":
                in_commands = True
                continue
            if in_commands:
                m = re.match(r"^  ([a-z][a-z0-9-]*)\s", line + " ")
                if m:
                    names.add(m.group(1))
                elif not line.startswith("   "):
                    in_commands = False
        names.discard("help")
        return frozenset(names | {"help"}) if names else frozenset()


def code_spans(text: str):
    """(line number, text) of every inline code span and code-block line."""
    in_block = False
    for no, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line):
            in_block = not in_block
            continue
        if in_block:
            yield no, line
        else:
            for m in INLINE.finditer(line):
                yield no, m.group(1)


def check_file(md: Path, tops: set[str], commands: Commands | None) -> list[str]:
    problems: list[str] = []
    rel = md.relative_to(REPO) if md.is_relative_to(REPO) else md
    text = md.read_text(encoding="utf-8")
    in_block = False
    for no, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line):
            in_block = not in_block
            continue
        if in_block:
            continue
        for m in LINK.finditer(line):
            target = m.group(1).split("#", 1)[0]
            if not target or re.match(r"^[a-z]+:", target):
                continue
            if not (md.parent / target).exists():
                problems.append(f"{rel}:{no}: the link {target} names no file")
    seen: set[tuple[int, str]] = set()
    for no, span in code_spans(text):
        for token in re.split(r"[\s=,;()\"']+", span):
            token = re.sub(r":\d+(-\d+)?$", "", token.rstrip(".:"))
            if not token or PLACEHOLDER.search(token) or not PATHLIKE.match(token):
                continue
            first = token.split("/", 1)[0]
            if first not in tops or ("/" not in token and first != token):
                continue
            if (no, token) in seen:
                continue
            seen.add((no, token))
            if not (REPO / token).exists() and not ignored(token):
                problems.append(f"{rel}:{no}: the path {token} does not exist")
        if commands is None:
            continue
        for m in COMMAND.finditer(span):
            words = m.group(1).split()
            top = commands.sub()
            if words[0] not in top:
                problems.append(
                    f"{rel}:{no}: `gucr {words[0]}` is not a gucr subcommand "
                    f"(gucr has: {', '.join(sorted(top))})"
                )
                continue
            nested = commands.sub(words[0])
            if nested and len(words) > 1 and words[1] not in nested:
                problems.append(
                    f"{rel}:{no}: `gucr {words[0]} {words[1]}` is not a subcommand of "
                    f"gucr {words[0]} (it has: {', '.join(sorted(nested))})"
                )
    return problems


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gucr", type=Path, help="the gucr binary (subcommands are not checked without it)")
    ap.add_argument("files", nargs="*", type=Path, help="Markdown files (default: every tracked *.md)")
    args = ap.parse_args()
    commands = None
    if args.gucr is not None:
        if not args.gucr.is_file():
            print(f"check-docs: {args.gucr} does not exist; build it (cargo build -p gucr-cli)")
            return 1
        commands = Commands(args.gucr.resolve())
        if not commands.sub():
            print(f"check-docs: `{args.gucr} --help` lists no subcommands")
            return 1
    files = [f.resolve() for f in args.files] or [REPO / p for p in git("ls-files", "*.md")]
    tops = top_level()
    problems = [p for f in files for p in check_file(f, tops, commands)]
    for p in problems:
        print(p)
    if problems:
        print(f"check-docs: {len(problems)} problem(s) in {len(files)} Markdown files")
        return 1
    print(f"check-docs: {len(files)} Markdown files name only existing paths and subcommands")
    return 0


if __name__ == "__main__":
    sys.exit(main())
