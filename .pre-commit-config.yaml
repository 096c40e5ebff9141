# pre-commit install   (once per clone; the dev extra installs pre-commit)
# The same checks as `./dev lint`, on the staged files; `./dev lint` adds mypy.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7  # the ruff pinned in pyproject.toml's dev extra
    hooks:
      - id: ruff-check
        args: [--fix]
      - id: ruff-format
