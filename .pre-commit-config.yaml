# The checks .ci/run runs before the tests, on every commit:
#   pip install -e ".[test,lint]" && pre-commit install      (`pre-commit run -a`: all files)
# Settings live in pyproject.toml ([tool.ruff], [tool.mypy]), so `ruff check .`, `ruff format --check .`
# and `mypy` give the same answers by hand.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7  # the ruff of the `lint` extra (ruff==0.17.7): keep the two in step
    hooks:
      - id: ruff-check
      - id: ruff-format
  - repo: local
    hooks:
      # mypy runs in the project's environment so that it sees torch, attrs and the packages' own types,
      # on the whole of [tool.mypy] packages (a change in one module can break its users).
      - id: mypy
        name: mypy
        entry: mypy
        language: system
        types: [python]
        pass_filenames: false
        require_serial: true
