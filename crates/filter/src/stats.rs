//! What the filter reports of its own work: counters of what it did and
//! refused, and what the last camera update did.

/// Counters of what the filter did and refused.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FilterStats {
    /// Points whose anchor clone left the state and that were anchored at
    /// its estimate instead.
    pub points_reanchored: u64,
    /// Points whose anchor clone left the state before their depth was
    /// known, and that were anchored at the newest clone instead.
    pub points_moved_to_newer_clone: u64,
    /// IMU samples used.
    pub imu_updates: u64,
    /// Camera frames that updated the state.
    pub camera_updates: u64,
    /// Feature observations used in updates.
    pub features_used: u64,
    /// Observations refused by the 1-point RANSAC and the χ² gate.
    pub features_rejected: u64,
    /// Second updates of a frame, by observations RANSAC refused that pass
    /// the χ² gate once its inliers have corrected the state.
    pub rescue_updates: u64,
    /// Tracks not in the state that updated it through the clone window
    /// ([`crate::update::window`]).
    pub window_tracks_used: u64,
    /// Tracks the window update's χ² gate refused.
    pub window_tracks_gated: u64,
    /// Tracks whose point the clones' rays did not place in front of them.
    pub window_tracks_untriangulated: u64,
    /// Window updates made (one per frame at most).
    pub window_updates: u64,
    /// Views of another camera that joined the first camera's track of
    /// the same id (`window.stereo`).
    pub stereo_views: u64,
    /// Such views at an instant no clone was taken at: not used.
    pub stereo_views_unused: u64,
    /// Points added to the state.
    pub points_added: u64,
    /// Tracks not taken as points because their rays do not meet (no
    /// static point explains them).
    pub candidates_refused: u64,
    /// Times a track waited for a pose clone to see it (or to see it
    /// long enough ago to show its parallax).
    pub candidates_deferred: u64,
    /// Tracks that entered at the depth prior although a clone gave them
    /// parallax: the triangulated depth was less precise than a depth the
    /// filter takes as known (see `Filter::precise_triangulation`).
    pub triangulations_declined: u64,
    /// Points whose depth came from another camera's view at a clone
    /// (`window.stereo`), where the motion gave no precise one: as a
    /// triangulated point when precise, else as the mean of the depth
    /// prior.
    pub stereo_points: u64,
    /// Points removed from the state.
    pub points_dropped: u64,
    /// Tracks that jumped between frames (see `Filter::find_jumps`) and
    /// were started over.
    pub tracks_restarted: u64,
    /// Zero-velocity updates made (frames of the first camera found
    /// standing still).
    pub zero_velocity_updates: u64,
    /// Times the norm of gravity was measured (`‖γ‖ = g`): at the start,
    /// and whenever the filter's σ of it grew or the estimate left it.
    pub gravity_norm_updates: u64,
    /// Whether the gyro bias started from the gyro's mean over a still
    /// initial window (`initial.gyro_bias_from_still_start`).
    pub gyro_bias_from_still_start: bool,
    /// Reference points designated after the first three.
    pub reference_handovers: u64,
    /// Inputs refused: IMU or frames older than the filter's time.
    pub late_inputs: u64,
    /// Inputs refused: non-finite values.
    pub invalid_inputs: u64,
    /// IMU samples refused: the same reading, to the bit, more than
    /// `health.frozen_imu_repeats` times in a row.
    pub frozen_inputs: u64,
    /// Frames of a camera the filter was not configured with.
    pub unknown_camera: u64,
    /// Updates skipped because the innovation covariance was not positive
    /// definite (numerical trouble, should stay zero).
    pub singular_updates: u64,
    /// Times vision came back after it was lost (a gap of more than
    /// `health.vision_lost_after_s` without a camera update).
    pub vision_gaps: u64,
    /// Sensor time without a camera update in those gaps (the start
    /// included), s.
    pub blind_s: f64,
    /// The longest such gap, s.
    pub longest_blind_s: f64,
    /// Times the visual part was started over (every point dropped, the
    /// velocity's uncertainty widened) because frames with tracks kept
    /// coming while no update took them.
    pub visual_restarts: u64,
    /// Times a camera's feature source started over and its tracks were
    /// forgotten ([`crate::Filter::forget_tracks`]).
    pub feature_source_restarts: u64,
    /// Times the motion part was started over after an IMU gap longer
    /// than `health.input_gap_restart_s`.
    pub motion_restarts: u64,
    /// The longest of those gaps, s.
    pub longest_input_gap_s: f64,
    /// Times the images contradicted the IMU's prediction (most of a
    /// frame's established points far outside their gate) after a frame
    /// that did not: the pose's covariance was widened.
    pub imu_contradictions: u64,
    /// Frames that did so.
    pub contradicted_frames: u64,
    /// Times a bias was found to have moved by more than its covariance
    /// allowed over a window of frames, and was widened
    /// (`drift.rs`).
    pub bias_drifts: u64,
    /// Frames refused because no IMU sample came for longer than
    /// `health.input_gap_restart_s` before them.
    pub frames_across_imu_gaps: u64,
}

/// What one camera update did, for innovation plots.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CameraUpdateReport {
    /// Observations of points in the state.
    pub observed: usize,
    /// Used in the update.
    pub inliers: usize,
    /// RMS innovation of the inliers before the update, px.
    pub rms_innovation_px: f64,
    /// Mean innovation of the inliers before the update, px (x, y).
    pub mean_innovation_px: [f64; 2],
    /// The camera's pixel noise the update assumed, 1σ, px.
    pub pixel_sigma_px: f64,
    /// Tracks not in the state used through the clone window.
    pub window_tracks: usize,
}
