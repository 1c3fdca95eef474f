# The pipeline: simulate the demo campaign, ingest it into the lake, featurize, train every
# (force, method), report. Each stage runs the same `tirelake` command a person would; its
# params are the params.yaml keys it reads, so changing one reruns exactly what depends on it.
# Each stage's deps list every source file its command runs (tests/flows/test_dvc_deps.py checks it).
# Run with the project's environment on PATH: `make demo`, or `. .venv/bin/activate && dvc repro`.

stages:
  simulate:
    cmd: >-
      tirelake simulate --out data/campaigns/demo --truth data/truth/demo --force
      --figures reports/simulator
    deps:
      - src/tirelake/__init__.py  # every command: the package, the CLI, config and errors
      - src/tirelake/cli/__init__.py
      - src/tirelake/cli/exit.py
      - src/tirelake/config.py
      - src/tirelake/errors.py
      - src/tirelake/cli/simulate.py
      - src/tirelake/steps/__init__.py  # the step the command runs
      - src/tirelake/steps/simulate.py
      - src/tirelake/rig
      - src/tirelake/features  # features/campaign_figures marks the patch featurize finds
      - src/tirelake/lake/__init__.py
      - src/tirelake/lake/schemas.py
    params:
      - simulate.preset
      - simulate.seed
    outs:
      - data/campaigns/demo
      - data/truth/demo
      - reports/simulator:
          cache: false

  ingest:
    # the pipeline's campaign: params.yaml ingest.campaign (the simulated demo by default), passed to
    # every stage below, so a lake holding other campaigns too is never an error for the pipeline
    cmd: tirelake ingest ${ingest.campaign} --lake data/lake
    deps:
      - ${ingest.campaign}
      - src/tirelake/__init__.py  # every command: the package, the CLI, config and errors
      - src/tirelake/cli/__init__.py
      - src/tirelake/cli/exit.py
      - src/tirelake/config.py
      - src/tirelake/errors.py
      - src/tirelake/cli/ingest.py
      - src/tirelake/steps/__init__.py  # the step the command runs
      - src/tirelake/steps/ingest.py
      - src/tirelake/ingest
      - src/tirelake/lake
      - src/tirelake/rig/__init__.py  # the readers of the rig's export format
      - src/tirelake/rig/campaign.py
      - src/tirelake/rig/flattrac_io.py
      - src/tirelake/rig/tdms_io.py
      - src/tirelake/rig/test_plan.py
    params:
      - ingest.sync
      - ingest.wheel_speed
      - ingest.quality
    outs:
      - data/lake/runs
      - data/lake/signals
      - data/lake/forces
      - data/lake/campaigns

  featurize:
    cmd: tirelake featurize --lake data/lake --campaign ${ingest.campaign}
    deps:
      - data/lake/runs
      - data/lake/signals
      - data/lake/forces
      - data/lake/campaigns
      - src/tirelake/__init__.py  # every command: the package, the CLI, config and errors
      - src/tirelake/cli/__init__.py
      - src/tirelake/cli/exit.py
      - src/tirelake/config.py
      - src/tirelake/errors.py
      - src/tirelake/features
      - src/tirelake/cli/featurize.py
      - src/tirelake/steps/__init__.py  # the step the command runs
      - src/tirelake/steps/featurize.py
      - src/tirelake/lake
      - src/tirelake/rig/__init__.py
      - src/tirelake/rig/campaign.py  # the campaign named by its folder: its id from campaign.yaml
      - src/tirelake/rig/test_plan.py
    params:
      - featurize.cutoff_hz
      - featurize.filter_order
      - featurize.window_deg
      - featurize.step_deg
      - featurize.search_deg
      - featurize.recentre_deg
      - featurize.min_patch_deg
      - featurize.max_patch_deg
      - featurize.min_peak_fraction
      - featurize.edge_tolerance_deg
      - featurize.agree_deg
      - featurize.max_disagree_share
      - featurize.radial_level_tolerance
      - featurize.filter_tolerance
      - featurize.flag_reach
      - featurize.index_tolerance_counts
      - featurize.speed_jump
      - featurize.speed_neighbours
      - featurize.self_calibrate
      - featurize.calibration_clearance_deg
      - featurize.calibration_offset_prior_g
    outs:
      - data/lake/revolutions
      - data/lake/sensor_calibration

  train:
    # one stage per method, each training it for Fx, Fy and Fz: all its fits in one pool on every
    # core (a stage per (force, method) paid the start-up of the tools fifteen times)
    foreach: ${train.methods}
    do:
      cmd: tirelake train --method ${item} --campaign ${ingest.campaign} --out models
      deps:
        - data/lake/revolutions
        - src/tirelake/__init__.py  # every command: the package, the CLI, config and errors
        - src/tirelake/cli/__init__.py
        - src/tirelake/cli/exit.py
        - src/tirelake/config.py
        - src/tirelake/errors.py
        - src/tirelake/cli/train.py
        - src/tirelake/cli/progress.py
        - src/tirelake/steps/__init__.py  # the step the command runs
        - src/tirelake/steps/train.py
        - src/tirelake/steps/train_params.py
        - src/tirelake/models
        - src/tirelake/features/__init__.py
        - src/tirelake/features/calibration.py  # features.params (the window count) and its imports
        - src/tirelake/features/params.py
        - src/tirelake/features/table.py
        - src/tirelake/lake
        - src/tirelake/rig/__init__.py  # the campaign named by its folder: its id from campaign.yaml
        - src/tirelake/rig/campaign.py
        - src/tirelake/tracking.py
      params:
        - train.${item}
        - train.forces
        - train.registered
        - train.axes
        - train.protocols
        - train.n_splits
        - train.random_state
        - train.champion_protocol
      outs:
        - models/Fx-${item}  # train.forces: one folder per force
        - models/Fy-${item}
        - models/Fz-${item}

  calibration-effect:
    # the fast methods on corrected and on uncorrected windows (the sensor's self-calibration)
    cmd: >-
      tirelake calibration-effect --lake data/lake --campaign ${ingest.campaign}
      --out reports/calibration_effect.json --models models
    deps:
      - data/lake/revolutions
      - data/lake/sensor_calibration
      - models  # the corrected side as the train stages measured it: not fitted twice
      - src/tirelake/__init__.py  # every command: the package, the CLI, config and errors
      - src/tirelake/cli/__init__.py
      - src/tirelake/cli/exit.py
      - src/tirelake/config.py
      - src/tirelake/errors.py
      - src/tirelake/cli/report.py  # with `report`: the whole of report/ (tests/flows/test_dvc_deps.py)
      - src/tirelake/cli/progress.py
      - src/tirelake/report
      - src/tirelake/models
      - src/tirelake/steps/__init__.py  # the steps the commands run (report/calibration-effect)
      - src/tirelake/steps/calibration_effect.py
      - src/tirelake/steps/report.py
      - src/tirelake/steps/train.py
      - src/tirelake/steps/train_params.py
      - src/tirelake/features/__init__.py
      - src/tirelake/features/calibration.py
      - src/tirelake/features/installation.py
      - src/tirelake/features/params.py
      - src/tirelake/features/table.py
      - src/tirelake/lake
      - src/tirelake/rig/__init__.py  # the campaign named by its folder: its id from campaign.yaml
      - src/tirelake/rig/campaign.py
      - src/tirelake/tracking.py
    params:
      - train.methods
      - train.physics
      - train.nn
      - train.rf
      - train.gbm
      - train.axes
      - train.random_state
    outs:
      - reports/calibration_effect.json:
          cache: false

  report:
    cmd: >-
      tirelake report --models models --lake data/lake --campaign ${ingest.campaign} --out reports
      --no-print
    deps:
      - models
      - data/lake/revolutions
      - data/lake/sensor_calibration
      - reports/calibration_effect.json
      - src/tirelake/__init__.py  # every command: the package, the CLI, config and errors
      - src/tirelake/cli/__init__.py
      - src/tirelake/cli/exit.py
      - src/tirelake/config.py
      - src/tirelake/errors.py
      - src/tirelake/cli/report.py
      - src/tirelake/cli/progress.py
      - src/tirelake/report
      - src/tirelake/models  # report/figures draws with the models' own plots
      - src/tirelake/steps/__init__.py  # the steps the commands run (report/calibration-effect)
      - src/tirelake/steps/calibration_effect.py
      - src/tirelake/steps/report.py
      - src/tirelake/steps/train.py
      - src/tirelake/steps/train_params.py
      - src/tirelake/features/__init__.py
      - src/tirelake/features/calibration.py
      - src/tirelake/features/installation.py
      - src/tirelake/features/params.py
      - src/tirelake/features/table.py
      - src/tirelake/lake
      - src/tirelake/rig/__init__.py  # the campaign named by its folder: its id from campaign.yaml
      - src/tirelake/rig/campaign.py
      - src/tirelake/tracking.py
    params:
      - report.figure_method
      - train.champion_protocol
    outs:  # `make demo` prints the table, once, at the end
      - reports/nrms_table.md:
          cache: false
      - reports/figures:
          cache: false
      - reports/plots:
          cache: false
    metrics:
      - reports/metrics.json:
          cache: false

plots:
  - cv-folds:
      template: scatter
      x: fold
      y:
        reports/plots/cv_folds.csv: nrms
      title: "10-fold cross-validation NRMS (%) per fold (paper Fig. 17)"
  - nrms-by-method:
      template: bar_horizontal
      x: nrms
      y:
        reports/plots/nrms_by_method.csv: label
      title: "NRMS (%) by force/method and protocol (paper Figs. 18-20)"
  - fy-vs-slip:
      template: scatter
      x: slip_angle_deg
      y:
        reports/plots/fy_vs_slip.csv: [fy_measured_n, fy_estimated_n]
      title: "Fy against slip angle, test revolutions (paper Fig. 15)"
  - estimates-fz:
      template: linear
      x: test_revolution
      y:
        reports/plots/estimates_Fz.csv: [measured_n, nn, rf, rnn]
      title: "Fz measured and estimated, test revolutions (paper Figs. 8-12, 18)"
  - estimates-fy:
      template: linear
      x: test_revolution
      y:
        reports/plots/estimates_Fy.csv: [measured_n, nn, rf, rnn]
      title: "Fy measured and estimated (paper Figs. 13-14, 19)"
  - estimates-fx:
      template: linear
      x: test_revolution
      y:
        reports/plots/estimates_Fx.csv: [measured_n, nn, rf, rnn]
      title: "Fx measured and estimated (paper Figs. 16, 20)"
  - reports/figures:
      title: "The report's PNG figures"
