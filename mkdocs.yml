site_name: sphnn
site_description: Stochastic port-Hamiltonian systems and port-Hamiltonian neural networks in JAX
repo_name: sphnn
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks/
  scripts/
  figures/*.json

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      primary: indigo

hooks:
  - docs/hooks/api_pages.py

markdown_extensions:
  - admonition
  - attr_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.details

extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_submodules: false
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            heading_level: 2

nav:
  - Getting started: index.md
  - A tour of the paper: paper_tour.md
  - Equations and functions: equations.md
  - Conventions and corrected theorems: conventions.md
  - Guides:
      - Your own system (tutorial): tutorial.md
      - The solver core: solver.md
      - Passivity: passivity.md
      - Interconnection: interconnection.md
      - Compositional learning: compositional.md
      - Circuits: circuits.md
      - Control: control.md
      - Coarse sampling: coarse_sampling.md
      - Scale-out: scale_out.md
      - Reliability: reliability.md
  - Experiments: experiments.md
  - Benchmarks: benchmarks.md
  - API reference: []
