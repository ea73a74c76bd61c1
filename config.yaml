# livelaban settings. Every key is described in docs/config.md; an unknown key or a wrong type is an error.

source:
  # Where frames come from: a driver URL (see `livelaban drivers`). The default replays the shipped demo
  # session on the wall clock, as a live system would deliver it.
  url: "replay:replay/demo.c3d?speed=1"
  # A CPU wake-up latency bound in microseconds held while `run` reads the source (Linux PM QoS,
  # /dev/cpu_dma_latency, needs root): 0 makes idle CPUs poll instead of halting, which halves a live
  # driver's latency tail (docs/drivers.md, "Latency") at the cost of cores that stay busy. null: none.
  cpu_latency_us: null

markers:
  # How the stream's marker or joint names map to the model's points: auto picks the preset whose names
  # the stream has (plug-in-gait, isb, motive, cmu-asf, bvh, model).
  preset: auto
  # The limbs that vote: each one the stream has is rated by the nets of its kind (arm, leg) and its votes
  # add into the performer's one boundary histogram; the ones it lacks are said once in the log.
  limbs: [right_arm, left_arm, right_leg, left_leg]
  # What each limb's votes weigh (1 when not given), e.g. {left_leg: 0.5}.
  weights: {}
  # The arm of single-arm uses (livelaban effort) and of plain points in map; left limbs are mirrored onto
  # the right-limb model.
  side: right
  # Per-point overrides, point -> list of marker names whose mean is the point, e.g. wrist: [RWRA, RWRB];
  # a plain point is the side limb's, left_arm.wrist or right_leg.knee name their limb.
  map: {}

resample:
  # The model rate. The Effort model was trained at 30 Hz; other rates are refused by the model loader.
  rate_hz: 30.0
  # Gaps (occluded points) up to this long are bridged by linear interpolation (valid samples at most
  # max_gap_s + 1.25 source periods apart); longer ones stay NaN and no candidate segment across them is
  # scored. The resampler's lag is ceil((max_gap_s + 1.25 / source rate) * rate_hz) model frames.
  max_gap_s: 0.2

normalize:
  # The source's vertical axis: auto takes what the driver reports (C3D: Z, BVH and ASF/AMC: Y).
  up_axis: auto
  # Valid frames over which the heading (sternum -> shoulder) and the scale (unit: upper arm + forearm
  # length) are averaged, causally (the current frame and the ones before it).
  scale_frames: 30

model:
  # The arms' Effort model (ONNX). Empty: the model shipped in the package for model.mode.
  path: ""
  # The legs' Effort model (trained for legs: livelaban train --limb leg). Empty: the shipped one.
  leg_path: ""
  # onnxruntime intra-op threads (1 keeps a core free for capture and OSC).
  threads: 1
  # ensemble: the paper's 121 boundary-variant nets per factor, averaged (livelaban/models/effort.onnx);
  # distilled: one net per factor on the unshifted segment, trained to give the ensemble's mean rating
  # (livelaban/models/effort-distilled.onnx, `livelaban distill`): several times cheaper per frame, so that
  # four limbs fit the live budget, and 5 frames less lag; scorer.max_shift is then the model's, 0.
  mode: ensemble
  # What rates the arms' Effort (Segment events, livelaban effort): separate: the rating model (rating_path;
  # empty: livelaban/models/effort-rating.onnx, trained on three stylisation methods and real base motions,
  # distilled), which rates motion made by others better than the vote model; the votes, and so the boundaries,
  # stay the vote model's (docs/decisions.md 37). votes: the vote model rates too (the paper).
  rating: separate
  rating_path: ""

scorer:
  # Candidate segment lengths in model frames (paper: 2/3 s to 3 1/3 s at 30 Hz).
  min_len: 20
  max_len: 100
  # Boundary variants: shifts (ds, de) in [-max_shift, max_shift]^2 (paper: 5, so 121 variants).
  max_shift: 5
  # hard: a properly classified segment adds 1 at its start and end; soft: adds its confidence.
  vote: hard
  # A segment is properly classified when, for every factor, the winning class's mean rating over the
  # variants is at least this.
  # The shipped model rates a mis-cut candidate with all outputs near 0 (docs/decisions.md 14), so this is low.
  confidence: 0.2
  # What a segment's start vote weighs, its end vote weighing 1 (the paper: 1).
  start_weight: 1.0
  # A segment votes only if its limb's wrist (ankle) spans at least this many limb lengths over it: a limb
  # at rest has no gesture to cut. 0: every properly classified segment votes (the paper's one arm).
  min_extent: 0.1

peaks:
  # threshold: the paper's pair of dynamic thresholds; extrema: pruned local maxima/minima (both as in
  # the paper, for reproduction); causal: the fast final picker (peaks.causal), past bins only and a
  # fall made certain by the votes still to come (the default: decided 3.6 s after the frame, not 6.3 s).
  method: causal
  # Bins in the moving average that makes the dynamic threshold (paper: 100).
  window: 100
  # threshold method: the minimum peak size; the thresholds sit half of it above and below the average.
  min_peak: 2.0
  # extrema method: consecutive surviving extrema differ in height by at least this.
  prune: 32.0
  # Send provisional boundaries (from end votes, 5 frames late) before the final ones.
  provisional: true
  # The provisional picker sees only end votes (1 / (1 + start_weight) of the final height): its min_peak
  # and prune are the ones above times this.
  provisional_scale: 0.5
  # Where a peak's boundary sits: max (the paper's: its highest bin) or centroid (the centre of mass of
  # the peak's bins above its floor, at most window / 2 bins from the maximum).
  locate: centroid
  # Boundaries closer than this many frames are merged, the higher staying (0: off); adds min_gap - 1
  # frames of lag. confidence, start_weight, min_peak, prune, provisional_scale, locate and min_gap: chosen
  # by `python bench/tune_segmenter.py` (seeds 1-4, not the demo).
  min_gap: 30
  # The provisional picker: causal (the fast one, peaks.causal_provisional: decided `fall` bins after its
  # peak, within half a second) or same (the final picker's method on the end votes, scaled by
  # provisional_scale, about 3 s late).
  provisional_method: causal
  # The fast final picker (method: causal), on every vote: a bin higher than the `pre` bins before it and
  # the `fall` bins after it, the last of those at least `drop` lower, more than min_peak / 2 above the mean
  # of the last `window` bins, at least min_gap after the last one; reported `shift` frames later. The
  # segmenter bounds the bins after a final peak by the votes still to come, so a peak is decided as soon
  # as it is final and its fall is certain (at once, for most): 3.6 s after its frame.
  causal:
    window: 70
    min_peak: 2.0
    pre: 10
    fall: 8
    min_gap: 20
    locate: max
    drop: 4.0
    shift: 2
  # The fast provisional picker on the end votes: a bin higher than the `pre` bins before it and the
  # `fall` bins after it, the last of those at least `drop` lower, more than min_peak / 2 above the mean
  # of the last `window` bins, at least min_gap after the last one (the first stays); reported `shift`
  # frames later (the end votes peak before the boundary). causal and causal_provisional: chosen by
  # `python bench/tune_segmenter.py --only causal` (seeds 1-4, not the demo).
  causal_provisional:
    window: 100
    min_peak: 0.0
    pre: 5
    fall: 1
    min_gap: 15
    locate: max
    drop: 0.0
    shift: 6

phrases:
  # The phrase level above the gestures (docs/config.md, decision 25): a two-window test over the whole
  # body's posture and movement quality, snapped to the gesture boundaries. false: gestures only.
  enabled: true
  # Frames in each window, the least novelty of a phrase boundary, the frames around it it must top
  # (window, threshold, radius: chosen by `python bench/tune_phrases.py` on spliced sessions, not CMU 86).
  window: 60
  threshold: 0.5
  radius: 60
  # Frames between phrase boundaries at least; frames within which a phrase boundary moves onto a gesture
  # boundary; frames over which the body size is averaged.
  min_gap: 60
  snap: 15
  scale_frames: 30

osc:
  # Where events go: udp://host:port or tcp://host:port, one or more.
  targets: ["udp://127.0.0.1:9000"]
  # Address prefix of every message (see docs/osc.md).
  prefix: /livelaban
  # Seconds between status messages.
  status_interval_s: 1.0
