# pre-commit install   (then every commit runs these on the changed files; `pre-commit run -a`: all files)
# Settings live in pyproject.toml ([tool.ruff], [tool.mypy]); `pip install -e ".[lint]"` installs the tools.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7  # the ruff of the `lint` extra
    hooks:
      - id: ruff-check
      - id: ruff-format
  - repo: local
    hooks:
      # mypy runs in the project's environment so that it sees torch, attrs and the packages' own types.
      - id: mypy
        name: mypy
        entry: mypy
        language: system
        types: [python]
        pass_filenames: false  # the packages come from [tool.mypy] packages
