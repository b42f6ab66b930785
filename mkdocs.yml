# The tiltd docs site: `pip install ".[docs]"`, then `mkdocs serve` (or `mkdocs build --strict`,
# which the test suite runs: tests/docs/test_site.py).
site_name: tiltd
site_description: Real-time control daemon for a two-DOF palm that picks objects by tilting them
docs_dir: docs
site_dir: site
strict: true
hooks:
  - mkdocs_hooks.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences
  - pymdownx.details

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]

validation:
  omitted_files: info
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Parts:
      - Motor layer and profiles: motor.md
      - Daemon and real time: daemon.md
      - The real-time core: realtime.md
      - Configuration reference: configuration.md
      - Planning: planning.md
      - The pick: pick.md
      - "Designing the robot: robot design": design.md
      - Teleop and security: teleop.md
      - Teleop deployment files: deploy/README.md
      - Recording and replay: recording.md
      - Simulator: simulator.md
  - Operating:
      - Deployment on the robot: deployment.md
      - Safety: safety.md
      - Command line: cli.md
      - Benchmarks: benchmarks.md
      - Troubleshooting: troubleshooting.md
  - Architecture: ARCHITECTURE.md
  - Where things moved: moved.md
  - Measured results:
      - results/index.md
      - Motor bus: results/motor-bus.md
      - Control loop: results/loop.md
      - Real-time core: results/realtime.md
      - Force-closure maps: results/planning.md
      - Pick campaigns: results/pick.md
      - Verdicts and the envelope: results/envelope.md
      - "Motion-force against motion": results/report-modes.md
      - The paced demo: results/demo.md
      - Teleop latency: results/teleop.md
      - Faults: results/faults.md
      - Recording: results/recording.md
  - API:
      - api/index.md
      - Motor layer: api/motor.md
      - Daemon: api/runtime.md
      - Control: api/control.md
      - Mechanics: api/mechanics.md
      - Teleop: api/teleop.md
      - Recording: api/record.md
      - Simulator: api/sim.md
