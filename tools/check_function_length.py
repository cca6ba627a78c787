#!/usr/bin/env python3
"""Fail when a function under the given folders has more than MAX lines of code.

Lines of code are the lines of a function's body that hold code: its
docstring, comments and blank lines do not count (nor do nested functions,
which are measured on their own). `make lint` runs it over src/.

Usage: ``tools/check_function_length.py [--max N] PATH...``
"""

from __future__ import annotations

import argparse
import ast
import io
import sys
import tokenize
from pathlib import Path

DEFAULT_MAX = 60


def code_lines(source: str) -> set[int]:
    """Line numbers that carry a token other than a comment, newline or string-only docstring."""
    lines: set[int] = set()
    skip = {tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT,
            tokenize.ENDMARKER, tokenize.ENCODING}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type not in skip:
            lines.update(range(tok.start[0], tok.end[0] + 1))
    return lines


def _docstring_lines(node: ast.AST) -> set[int]:
    body = getattr(node, 'body', [])
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
            and isinstance(body[0].value.value, str):
        return set(range(body[0].lineno, (body[0].end_lineno or body[0].lineno) + 1))
    return set()


def long_functions(path: Path, limit: int) -> list[str]:
    """``file:line: name has N lines of code (max M)`` for each function over ``limit``."""
    source = path.read_text()
    tree = ast.parse(source, filename=str(path))
    code = code_lines(source)
    found = []
    funcs = [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]
    for func in funcs:
        own = set(range(func.lineno, (func.end_lineno or func.lineno) + 1))
        for inner in ast.walk(func):
            if inner is not func and isinstance(inner, (ast.FunctionDef, ast.AsyncFunctionDef,
                                                        ast.ClassDef)):
                own -= set(range(inner.lineno, (inner.end_lineno or inner.lineno) + 1))
        count = len((own & code) - _docstring_lines(func))
        if count > limit:
            found.append(f'{path}:{func.lineno}: {func.name} has {count} lines of code '
                         f'(max {limit})')
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--max', type=int, default=DEFAULT_MAX, help='default %(default)s')
    parser.add_argument('paths', nargs='+', type=Path)
    args = parser.parse_args(argv)
    problems = []
    for root in args.paths:
        files = [root] if root.is_file() else sorted(root.rglob('*.py'))
        for path in files:
            problems += long_functions(path, args.max)
    for line in problems:
        print(line)
    return 1 if problems else 0


if __name__ == '__main__':
    sys.exit(main())
