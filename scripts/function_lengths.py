#!/usr/bin/env python3
"""The longest functions of each source folder:
`python3 scripts/function_lengths.py [--root DIR] [N]` (N per folder, default 3; DIR: another
checkout).

A function is a brace block opened at the end of a line that looks like a definition (a name
followed by a parameter list) outside another function's body; its length is its lines from
that line to its closing brace. Lambdas and class bodies count within the function or are not
functions. Strings and comments are skipped well enough for this code base (raw strings too).
"""
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FOLDERS = ["dem", "pipeline", "calibration", "xray", "layer", "db"]
NOT_FN = re.compile(r"^\s*(if|for|while|switch|catch|else|do|namespace|class|struct|enum)\b")


def strip(text):
    """The text with string literals, raw strings, comments and preprocessor lines blanked
    (lines kept)."""
    text = "\n".join("" if l.lstrip().startswith("#") else l for l in text.split("\n"))
    out, i, n = [], 0, len(text)
    while i < n:
        if text.startswith("//", i):
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif text.startswith("/*", i):
            j = text.find("*/", i + 2)
            j = n if j < 0 else j + 2
            out.append("\n" * text.count("\n", i, j))
            i = j
        elif text.startswith('R"', i):
            m = re.match(r'R"([^(]*)\(', text[i:])
            end = ")" + m.group(1) + '"'
            j = text.find(end, i)
            j = n if j < 0 else j + len(end)
            out.append('""' + "\n" * text.count("\n", i, j))
            i = j
        elif text[i] in "\"'":
            q, j = text[i], i + 1
            while j < n and text[j] != q:
                j += 2 if text[j] == "\\" else 1
            out.append(q + q)
            i = j + 1
        else:
            out.append(text[i])
            i += 1
    return "".join(out)


HEAD = re.compile(r"([~\w:]+(?:<[^<>]*>)?)\s*\([^{};]*\)[^{};()]*$", re.S)
KEYWORDS = ("if", "for", "while", "switch", "catch", "return", "sizeof", "decltype")


def functions(path):
    """(length, name, place) of each function defined in `path`."""
    text = strip(path.read_text())
    found, depth, fn_depth, start_line, name = [], 0, None, 0, ""
    head, head_line, line = [], 0, 1
    for c in text:
        if c == "\n":
            line += 1
        if c == "{":
            h = re.sub(r"\[\[.*?\]\]", "", "".join(head)).strip()
            m = HEAD.search(h)
            if fn_depth is None and m and not NOT_FN.match(h) and "=" not in h.split("(")[0] \
                    and m.group(1).split("::")[-1] not in KEYWORDS:
                fn_depth, start_line, name = depth, head_line, m.group(1)
            depth += 1
            head = []
        elif c == "}":
            depth -= 1
            if fn_depth is not None and depth == fn_depth:
                found.append((line - start_line + 1, name, f"{path.relative_to(ROOT)}:{start_line}"))
                fn_depth = None
            head = []
        elif c == ";":
            head = []
        else:
            if not head and not c.isspace():
                head_line = line
            if head or not c.isspace():
                head.append(c)
    return found


def main():
    global ROOT
    args = sys.argv[1:]
    if len(args) >= 2 and args[0] == "--root":
        ROOT = Path(args[1]).resolve()
        args = args[2:]
    top = int(args[0]) if args else 3
    for folder in FOLDERS:
        rows = []
        for p in sorted((ROOT / folder).rglob("*")):
            if p.suffix in (".cpp", ".h"):
                rows += functions(p)
        rows.sort(reverse=True)
        for length, name, where in rows[:top]:
            print(f"{folder:12s} {length:5d}  {name}  {where}")


if __name__ == "__main__":
    main()
