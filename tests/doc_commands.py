"""The shell commands a document shows: every line of its fenced ``bash`` / ``sh`` blocks, with
backslash continuations joined, comments dropped and ``&&`` chains split, as argv lists (what a
reader pastes, so what tests of the docs run or inspect)."""
import os
import shlex

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHELL_FENCES = ("bash", "sh", "shell", "console")


def fenced_blocks(text: str):
    """``[(language, first_line_number, [lines])]`` of the fenced blocks of a markdown text; the
    line numbers count from 1 and name the first line inside the fence."""
    blocks, current = [], None
    for number, line in enumerate(text.splitlines(), 1):
        if line.lstrip().startswith("```"):
            if current is None:
                current = (line.strip()[3:].strip(), number + 1, [])
            else:
                blocks.append(current)
                current = None
        elif current is not None:
            current[2].append(line)
    return blocks


def shell_commands(text: str):
    """``[(line_number, argv)]``: each command of the shell blocks of a markdown text, one per
    ``&&`` part, comment-only lines left out."""
    commands = []
    for language, first, lines in fenced_blocks(text):
        if language not in SHELL_FENCES:
            continue
        joined, start = "", None
        for offset, line in enumerate(lines):
            start = first + offset if start is None else start
            if line.rstrip().endswith("\\"):
                joined += line.rstrip()[:-1] + " "
                continue
            joined += line
            argv = shlex.split(joined, comments=True)
            part = []
            for token in argv + ["&&"]:
                if token == "&&":
                    if part:
                        commands.append((start, part))
                    part = []
                else:
                    part.append(token)
            joined, start = "", None
    return commands


def doc_commands(doc: str):
    """:func:`shell_commands` of a document given by its path from the repository root."""
    with open(os.path.join(ROOT, doc), encoding="utf-8") as f:
        return shell_commands(f.read())
