site_name: qmanip
site_description: Sound bounds, action pruning and learning for reward adaptation in tabular RL (Q-Manipulation)
repo_name: qmanip
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.arithmatex:
      generic: true
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: true
            separate_signature: true
            heading_level: 2
not_in_nav: |
  REPORT.md
  examples/*
validation:
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    unrecognized_links: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - User guide:
      - Concepts: guide/concepts.md
      - Your own problem: guide/problems.md
      - Learning on what is left: guide/learning.md
      - Gymnasium and MaskablePPO: guide/gymnasium.md
      - Beyond the paper (intervals, shift): guide/beyond.md
      - Multi-objective (MO-Gymnasium): guide/multi-objective.md
      - Reproducing the paper: guide/reproduce.md
      - Compare your own method: PLUGINS.md
  - Theory:
      - Soundness: theory/soundness.md
      - Transfer across a change of dynamics: SHIFT.md
      - Solved preferences as sources: theory/preferences.md
      - Every tolerance: TOLERANCES.md
      - The paper, in the code: theory/paper-map.md
      - The paper's text and the authors' code: theory/fidelity.md
  - Results:
      - A full reproduction: full-reproduction.md
  - API reference:
      - qmanip: api/index.md
      - qmanip.model: api/model.md
      - qmanip.solve: api/solve.md
      - qmanip.bounds: api/bounds.md
      - qmanip.kernels: api/kernels.md
      - qmanip.fidelity and qmanip.domains: api/domains.md
      - qmanip.gym: api/gym.md
      - qmanip.learning: api/learning.md
      - qmanip.experiments: api/experiments.md
      - Command line: api/cli.md
  - Developers:
      - Working on qmanip: developers/index.md
      - Mutation testing: developers/mutation.md
