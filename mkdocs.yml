site_name: jaxleg
site_description: Differentiable adaptive control of a 4-DoF robot leg, in JAX
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features: [navigation.sections, content.code.copy]
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The leg: leg.md
  - Dynamics and regressors: dynamics.md
  - The closed loop: closed-loop.md
  - The command line: command-line.md
  - The Monte Carlo: monte-carlo.md
  - What the Monte Carlo says: statistics.md
  - Tuning: tuning.md
  - Identification: identification.md
  - Precision: precision.md
  - Performance:
      - Current results: benchmarks/README.md
      - History: benchmarks/HISTORY.md
  - Notebooks:
      - Overview: notebooks.md
      - 01 The paper's experiment: notebooks/01_paper_reproduction.ipynb
      - 02 Monte Carlo: notebooks/02_monte_carlo.ipynb
      - 03 Differentiable tuning: notebooks/03_differentiable_tuning.ipynb
      - 04 Adaptive laws: notebooks/04_adaptive_laws.ipynb
      - 05 Convergence statistics: notebooks/05_convergence_statistics.ipynb
      - 06 Any robot: notebooks/06_any_robot.ipynb
  - API reference: api.md
  - Changelog: changelog.md
plugins:
  - search
  - mkdocs-jupyter:
      execute: false
      include_source: true
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            show_submodules: false
            members_order: alphabetical
            show_root_heading: false
            show_source: false
            show_if_no_docstring: true
            docstring_style: google
            docstring_options:
              warn_missing_types: false
            show_signature_annotations: true
            separate_signature: true
markdown_extensions:
  - tables
  - admonition
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
