site_name: offboard
site_description: An adaptive, position-constrained quadrotor controller over MAVLink
docs_dir: docs
strict: true
exclude_docs: |
  gen_reference.py
theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Tutorials:
      - Loopback (offboard sim): tutorials/loopback.md
      - PX4 / ArduPilot SITL (offboard fly): tutorials/sitl.md
      - "A real vehicle: identify, compensate, fly": tutorials/real-vehicle.md
      - A campaign: tutorials/campaign.md
      - A fleet: tutorials/fleet.md
  - How-to:
      - What it survives: howto/robustness.md
      - The autopilot's controller as baseline: howto/baseline.md
      - Analyze a flight: howto/analyze.md
      - Reports in the browser: report.md
      - Identify an inner loop: howto/identify.md
      - A simulated vehicle that predicts real flights: howto/vehicle-prediction.md
      - Compensate for the autopilot: howto/compensation.md
      - "Bounds that hold: the barrier's margin": howto/barrier-margin.md
      - Late telemetry (latency): howto/latency.md
      - The fence on the vehicle: howto/fence.md
      - Paths from files: howto/paths.md
      - Moving corridors: howto/corridors.md
      - A ground station (--gcs): howto/gcs.md
      - The compiled kernel: howto/kernel.md
      - The compiled outer law in the runner (--law): howto/compiled-law.md
      - The simulated vehicle (offboard vehicle): howto/vehicle.md
  - Paper:
      - The paper: paper.md
      - Reproduced (offboard compare): paper/reproduction.md
      - Errata: paper/errata.md
  - Results:
      - The envelope: results/envelope.md
      - Speed: results/speed.md
      - Known limits: results/limits.md
  - Reference:
      - Configuration: reference/config.md
      - Command line: reference/cli.md
      - Architecture: architecture.md
      - Layout: reference/layout.md
      - Runner: runner.md
      - Simulated vehicle: vehicle.md
