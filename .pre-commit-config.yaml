# pre-commit install; the same check CI runs (.ci/run): ruff with pyproject.toml's settings.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff
