site_name: shoal
site_description: Relative localisation of underwater robot swarms from acoustic ranges, compass, depth and speed
docs_dir: docs
site_dir: site
strict: true

theme:
  name: material
  font: false          # no Google Fonts: the site works offline
  features:
    - navigation.sections
    - content.code.copy

validation:           # with strict: true, each of these fails the build
  nav:
    omitted_files: warn
    not_found: warn
  links:
    not_found: warn
    anchors: warn
    unrecognized_links: warn

exclude_docs: |
  _hooks/

hooks:
  - docs/_hooks/shoal_cli.py

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts: concepts.md
  - Formats:
      - Files: formats.md
      - Scenario files: scenario.md
      - The heartbeat on the wire: wire.md
  - Guides:
      - The simulator: simulator.md
      - The report: report.md
      - Evaluation: evaluation.md
      - Absolute position and sound speed: georef.md
      - "Method 2: heading and depth": method2.md
      - Smoothed estimates: smoother.md
      - Live operation: live.md
  - Command line: cli.md
  - Python API: api.md
  - Benchmarks:
      - Overview: benchmarks/index.md
      - Method 1: benchmarks/method1.md
      - Method 2: benchmarks/method2.md
      - Large swarms: benchmarks/swarm.md
      - Bounds: benchmarks/bounds.md
      - The movement vector: benchmarks/move.md
      - Logs without a cycle: benchmarks/irregular.md
      - Peers: benchmarks/peers.md
      - Simulator and link: benchmarks/simulator-link.md
      - Studies: benchmarks/study.md
      - "Real data: MURP UWB": real_data.md

markdown_extensions:
  - mkdocs-click
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            extensions:
              - docs/_hooks/griffe_sphinx_roles.py:SphinxRoles
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 3
            members_order: source
            show_if_no_docstring: false
            filters: ["!^_"]
