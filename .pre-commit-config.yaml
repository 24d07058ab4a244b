# The checks .ci/run makes, before each commit: `pip install pre-commit && pre-commit install`.
# Local hooks run the tools of the project's environment (`pip install -e ".[tests]"`), so the versions
# are the ones CI uses and nothing is fetched.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check --force-exclude
        language: system
        types_or: [python, pyi]
      - id: mypy
        name: mypy sb3_modt
        entry: mypy sb3_modt
        language: system
        pass_filenames: false
        types: [python]
