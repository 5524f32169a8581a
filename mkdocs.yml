# The documentation site: `pip install -e '.[docs]' && mkdocs build --strict` (warnings are
# errors; .ci/run builds it so).  MkDocs + mkdocstrings: the pages stay Markdown that reads on
# a repository browser as well, and the API pages come from the docstrings (numpy style) by
# static analysis (griffe), without importing CasADi or compiling anything.
site_name: hinf_opt
site_description: Fixed-structure H-infinity controller tuning
docs_dir: docs
strict: true
theme:
  name: readthedocs
nav:
  - Home: index.md
  - Tutorials:
      - Four PSS on a four-machine system: tutorials/four-machine.md
      - Static output feedback, open-loop unstable: tutorials/sof-unstable.md
  - Modelling: modelling.md
  - Results and reports: results.md
  - Command line: command-line.md
  - Thesis reproduction: thesis.md
  - Benchmark suite: benchmark.md
  - Layout: layout.md
  - API reference:
      - Problems and terms: api/problem.md
      - Plants and loops: api/model.md
      - Solvers: api/solvers.md
      - Results: api/result.md
      - Cases and families: api/cases.md
      - Settings: api/config.md
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
  - pymdownx.superfences
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
            show_if_no_docstring: false
            heading_level: 2
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
