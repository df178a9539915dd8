# Checks on the files a commit changes, with the tools the dev extra pins (`make install` puts them in .venv):
#   .venv/bin/pre-commit install           once: then they run before each commit
#   .venv/bin/pre-commit run --all-files   on the whole tree
# Data kept as it came is left alone, and so are the agents' examples: a run records their bytes' SHA-256.
exclude: ^(sim/household/data|tests/data|tests/alfworld_ref/fixtures|agents/examples)/
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: .venv/bin/ruff check --fix --force-exclude
        language: system
        types_or: [python, pyi]
      - id: ruff-format
        name: ruff format
        entry: .venv/bin/ruff format --force-exclude
        language: system
        types_or: [python, pyi]
      - id: codespell
        name: codespell
        entry: .venv/bin/codespell
        language: system
        types: [text]
        exclude: ^package-lock\.json$
      - id: end-of-file-fixer
        name: end-of-file fixer
        entry: .venv/bin/end-of-file-fixer
        language: system
        types: [text]
