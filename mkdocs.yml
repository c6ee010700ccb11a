# The documentation site: `make docs` builds it strictly (every warning, and every broken
# internal link or anchor, fails the build) into site/; `make test` builds it too.
site_name: formation-companion
site_description: A flight companion for PX4 multicopters that flies a formation collision-free
docs_dir: docs
site_dir: site
strict: true
exclude_docs: |
  hooks/


validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
  not_found: warn

hooks:
  - docs/hooks/config_reference.py
  - docs/hooks/results.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  # docs/emulator.md is sim/emulator/README.md, included where it stands (one copy of it).
  - pymdownx.snippets:
      base_path: [.]
      check_paths: true
  - pymdownx.superfences:
      custom_fences:
        - name: mermaid
          class: mermaid
          format: !!python/name:pymdownx.superfences.fence_code_format

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: sphinx
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
            heading_level: 2

# Every page must be in nav (validation.omitted_files: a page left out fails the build).
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The algorithm: algorithm.md
  - Configuration reference: configuration.md
  - Fleet bus interface: bus.md
  - The companion daemon: daemon.md
  - Security: security.md
  - Simulation:
      - Offline, emulator, runner: simulation.md
      - The PX4 emulator: emulator.md
      - Real PX4 SITL: px4.md
      - "The airframe's response and the margins": airframe-response.md
      - Testing your flight code: testing.md
  - Airspace and traffic:
      - Airspace and separate hosts: airspace.md
      - "Traffic: ADS-B, external trackers": adsb.md
      - "Safety over many encounters": encounters.md
  - The monitor: monitor.md
  - Deployment:
      - Containers and packages: deployment.md
      - On a real airframe: airframe.md
      - "Operating the fleet: routes, shapes": operations.md
      - "The geofence": geofence.md
      - "Clocks and the ground station": clocks-and-gcs.md
  - Benchmarks:
      - Benchmarks: benchmarks.md
      - "Crowds at scale": scale.md
      - "Results from the kept outputs": results.md
  - Development: development.md
  - API reference: api.md
