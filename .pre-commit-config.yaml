# pre-commit hooks (https://pre-commit.com): `pip install pre-commit && pre-commit install`.
# They run the project's own pinned ruff from .venv (`make setup`), so they work offline and agree
# with `make lint` and CI.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check --fix
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format
        language: system
        types: [python]
