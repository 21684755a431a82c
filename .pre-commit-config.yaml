# The same three checks as `make lint`, run from the project's .venv (`make test` creates it).
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format --check
        entry: .venv/bin/ruff format --check
        language: system
        types: [python]
      - id: basedpyright
        name: basedpyright
        entry: .venv/bin/basedpyright
        language: system
        types: [python]
        pass_filenames: false
