# Contributors: `pip install pre-commit && pre-commit install` runs the lint gate of `make lint`
# on each commit (the same ruff rules, from pyproject.toml; mypy on the core).
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff
        entry: .venv/bin/ruff check
        language: system
        types: [python]
      - id: mypy-core
        name: mypy (the core, strict)
        entry: .venv/bin/mypy companion/avoidance
        language: system
        pass_filenames: false
        files: ^companion/avoidance/
