# Every knob of the pipeline, one section per stage. DVC tracks these keys; the CLI and the
# Prefect flows read their defaults from here. Paths are relative to this file's folder.

simulate:
  preset: paper            # paper (the paper's Table 1 matrix, three days) | smoke (seconds per condition)
  seed: 20201013
  out: data/campaigns/demo # the simulated campaign folder, in the rig's export format
  truth: data/truth/demo   # the simulator's ground truth, kept apart from what a rig hands over

ingest:
  campaign: data/campaigns/demo  # the campaign dvc.yaml's pipeline ingests, trains and reports: every
                                 # stage passes it (its id is read from its campaign.yaml), so a lake
                                 # holding other campaigns too is never an error for the pipeline
  lake: data/lake                # the pipeline's lake, versioned by DVC (the CLI's default too)
  workers: 0               # processes/threads for the per-run work; 0 = one per core
  fsync: false             # fsync every part before the rename (slower; for power-loss safety)
  # The keys below are part of each run's input hash: changing one re-ingests.
  sync: {period_s: 1.0, pulse_s: 0.010, start_pulse_s: 0.100, threshold_v: 2.5, min_pulses: 3,
         max_drift_ppm: 500.0, edge_tolerance_s: 0.002}
  wheel_speed: {window_s: 0.05, max_rel_diff: 0.03, search_s: 2.0, max_lag_s: 0.25, min_correlation: 0.7,
                min_variation: 0.002}
  quality: {saturation_margin: 0.001, dropout_min_samples: 1, spike_level: 0.4, spike_jump: 0.4,
            index_tolerance: 0.05, end_mismatch_s: 2.0}

featurize:
  lake: data/lake
  # the paper's pre-processing (Sec. III); filter type and order are ours (the paper gives only 400 Hz)
  cutoff_hz: 400.0         # zero-phase Butterworth low-pass cut-off
  filter_order: 4          # applied forwards and backwards: effective order 8, zero phase
  window_deg: 35.0         # the window, in total, centred on the patch centre C (A = C-17.5°, E = C+17.5°)
  step_deg: 0.5            # one value per 0.5° of encoder angle: 71 points per axis
  # the sensor's self-calibration (docs/features.md "Self-calibration"): tilt, leaks, radial gain
  # and offsets estimated from the out-of-patch signal, the axes corrected before windows are cut
  self_calibrate: true     # false: windows from the uncorrected axes (the estimates are still recorded)
  calibration_clearance_deg: 75.0
  calibration_offset_prior_g: 0.1
  # finding the patch
  search_deg: 20.0
  recentre_deg: 5.0
  min_patch_deg: 3.0
  max_patch_deg: 36.0
  min_peak_fraction: 0.25
  edge_tolerance_deg: 3.0  # B and D within this of the radial dip's edges (the radial witness)
  agree_deg: 1.0           # C (B-D midpoint) and the radial dip's midpoint agree within this, or doubtful
  max_disagree_share: 0.2  # a run with more revolutions disagreeing than this is doubtful as a whole
  radial_level_tolerance: 0.25  # out-of-patch radial level vs omega^2 r (campaign's liner radius)
  # filter margin and how far a bad sample flags its neighbours
  filter_tolerance: 5.0e-5
  flag_reach: 0.01
  # irregular revolutions
  index_tolerance_counts: 2
  speed_jump: 0.05
  speed_neighbours: 5
  workers: 0               # 0 = one per core

train:
  lake: data/lake
  out: models              # <force>-<method>/: metrics.json, folds.json, predictions.parquet, model.skops
  mlflow_uri: mlflow.db    # sqlite file in the project (or a tracking server URL); MLFLOW_TRACKING_URI wins
  forces: [Fx, Fy, Fz]
  methods: [nn, rf, rnn, gbm, physics]
  protocols: [paper, kfold, grouped, lodo]
  champion_protocol: grouped   # the alias `champion` goes to the best method on runs it never saw
  n_splits: 10
  random_state: 0
  workers: 0               # fits side by side (threads); 0 = one per core. Not a DVC param: the
                           # outputs are the same for any number (src/tirelake/models/fitting.py)
  registered:              # the models estimate-forces, export-onnx and models:/tire-*@champion use
    maneuvers: all         # every labelled revolution (free rolling: Fy, Fx ~ 0 are labels too); or a list
    confidence: 0.9        # the prediction interval: conformal, calibrated on runs held out
    interval_adaptive: false  # true: the width grows with |F| (docs/models.md: why not by default)
    domain_components: 0.999  # the out-of-domain check's PCA: components up to this share of variance
    domain_quantile: 0.99  # its threshold: this share of held-out in-domain revolutions below it
  axes:                    # the paper: ax and az for Fx and Fz, all three axes for Fy
    Fx: [ax, az]
    Fy: [ax, ay, az]
    Fz: [ax, az]
  nn: {}                   # 10-5-1 logistic, full-batch Rprop, early-stopped (defaults: docs/models.md)
  rf:
    n_estimators: 100       # the paper used 100–150 trees; 120 cost a sixth more of the demo (docs/models.md)
  rnn: {}                  # GRU over 10 revolutions; {preset: paper} = SGD, lr 0.001, batch 50, 10000 epochs
  gbm: {}
  physics: {}

report:
  out: reports             # nrms_table.md, metrics.json, figures/, plots/
  figure_method: nn        # the estimator drawn in the per-condition figures (the paper's choice)

# The Prefect flows (`make serve`'s deployments) when a run names no lake: a working area of their
# own, outside what DVC versions, so `prefect deployment run …` never changes what `dvc status`
# checks (the pipeline's data/lake, models/, reports/). The lab's live lake; -p lake=… for another.
flows:
  lake: data/lab/lake
  models: data/lab/models  # train-models and the pipeline's training outputs (<force>-<method>/)
  reports: reports/pipeline  # the pipeline's and the report flow's tables: <reports>/<campaign id>/
