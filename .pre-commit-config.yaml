# pre-commit (install it once with `pipx install pre-commit`, then `pre-commit install`): the same checks the
# test suite runs, on the files of each commit. The hooks use the project's own tools from .venv (made by
# scripts/setup.sh), so they need no download and check against exactly the installed dependencies.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: .venv/bin/ruff check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format --check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy (strict; product, tests, benchmarks)
        entry: .venv/bin/mypy
        language: system
        pass_filenames: false
        types: [python]
      - id: codespell
        name: codespell (typos)
        entry: .venv/bin/codespell
        language: system
        types_or: [python, markdown, yaml, shell, toml]
