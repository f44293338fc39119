site_name: racfmu
site_description: Robust adaptive flight control (LQR-PI + MRAC + H-infinity compensator) as FMI co-simulation FMUs
docs_dir: docs
site_dir: build/site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
plugins:
  - search
  # the README is the front page: docs/index.md includes it, its links rewritten to the site's
  - include-markdown
  # docs/api.md: the public API's reference from the numpydoc docstrings
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [fmu_src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            heading_level: 3
            members_order: source
            filters: ["!^_"]
markdown_extensions:
  - tables
  - toc:
      permalink: true
  - admonition
  - pymdownx.superfences
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Commands: commands.md
  - Design: design.md
  - The FMUs and their interface: fmus.md
  - Native FMUs and platforms: native.md
  - Reproduction and findings: reproduction.md
  - Campaigns: campaigns.md
  - The battery: battery.md
  - For tool users: tool-users.md
  - API reference: api.md
  - Development: development.md
