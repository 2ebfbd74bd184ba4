//! The improved mode's tuning, in one named place: where its compliance yields faster or
//! slower, how fast it may insert, when its search starts and when an attempt gives up.
//! The paper's modes use none of it. What each value was measured against, and what was
//! tried and rejected, is in `docs/measurements.md`.

/// A compliance gain that applies past a depth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct GainPast {
    /// Deeper than this (m)…
    pub depth_m: f64,
    /// …the compliance yields this many times as fast.
    pub gain: f64,
}

/// Where the sleeves' grip acts on the plug face, and over which depths it builds up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct GripCentre {
    /// The centre's height on the face (m, along `y_c`; negative is below the centre).
    pub y_m: f64,
    /// From this depth (m), where the first pin (PE) meets its sleeve…
    pub from_depth_m: f64,
    /// …to this (m), where every sleeve grips in full, the push is taken to act there.
    pub full_depth_m: f64,
}

/// A sweep off the cavity's wall, across its centre, once the wall has let go of the nose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct CentringMove {
    /// Deeper than this (m), past the entrance chamfer, and shallower than `to_depth_m`,
    /// where the pins of a plug that got that far are in their sleeves, a sideways push is
    /// the cavity's wall's…
    pub from_depth_m: f64,
    /// See `from_depth_m` (m).
    pub to_depth_m: f64,
    /// …when above this (N); it points to the cavity's centre.
    pub wall_force_n: f64,
    /// Once the push has fallen below this (N) — the compliance has slid the nose back to
    /// rest on the wall, unloaded — the plug sweeps on, the way the wall pushed it…
    pub released_force_n: f64,
    /// …by this much (m)…
    pub travel_m: f64,
    /// …at this speed (m/s), once per attempt.
    pub speed_m_s: f64,
}

/// The tilt torque band over which insertion slows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct TorqueBand {
    /// Above this (N·m) insertion slows…
    pub slow_above_nm: f64,
    /// …and at this it stops.
    pub stop_at_nm: f64,
}

/// How the insertion arrives at full depth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct SeatingZone {
    /// Over the last this much before full depth (m)…
    pub length_m: f64,
    /// …the speed limit falls linearly to this (m/s).
    pub speed_m_s: f64,
}

/// The insertion speed once the plug has touched something.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct ContactSpeed {
    /// Once a contact force above this (N) has been felt…
    pub felt_above_n: f64,
    /// …insertion goes no faster than this (m/s) for the rest of the phase.
    pub max_m_s: f64,
}

/// When an attempt that stopped going deeper gives up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct NoProgress {
    /// No gain of [`Self::min_gain_m`] for this long (s), short of full depth…
    pub window_s: f64,
    /// …counts as no progress (m).
    pub min_gain_m: f64,
}

/// When an attempt that has turned away from the socket gives up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct TurnedAway {
    /// A tilt turned further than this from the attempt's start (rad)…
    pub max_turn_rad: f64,
    /// …while the measured depth is still below this (m)…
    pub below_depth_m: f64,
}

/// How a plug that does not come out is pulled harder.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct StuckPull {
    /// No gain of [`Self::min_gain_m`] outwards for this long (s)…
    pub after_s: f64,
    /// …counts as stuck (m)…
    pub min_gain_m: f64,
    /// …and the pull rises at this rate (N/s)…
    pub ramp_n_s: f64,
    /// …up to this (N).
    pub max_n: f64,
}

/// How a plug that has stopped near full depth is pressed home once.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct SeatingPress {
    /// No gain of [`Self::min_gain_m`] inwards for this long (s)…
    pub after_s: f64,
    /// …counts as stopped (m)…
    pub min_gain_m: f64,
    /// …and the push rises at this rate (N/s)…
    pub ramp_n_s: f64,
    /// …up to this (N)…
    pub max_n: f64,
    /// …holds it this long (s) and falls back to `F_ref` at the same rate.
    pub hold_s: f64,
}

/// Every constant of the improved mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct ImprovedTuning {
    /// "Not moving" for the search's block detector (m/s).
    pub search_blocked_speed_m_s: f64,
    /// No search this close to full depth (m): that is seating, not missing.
    pub search_not_near_seated_m: f64,
    /// How fast the tracked force returns to `F_ref` after a search (N/s).
    pub force_ramp_n_s: f64,
    /// Within this of full depth (m) the plug counts as seated for the tilt compliance…
    pub seated_zone_m: f64,
    /// …which then yields this many times as fast: slower, so the stiff seated plug's
    /// fast tilt mode does not meet the sensor's sampling and latency and ring.
    pub seated_tilt_gain: f64,
    /// …and its z law this many times as fast: pressed against the floor, the arm, the
    /// socket and the car's mount in series are a stiff spring (up to about 50 N/mm over
    /// the plausible range), and the paper's z admittance rings against it through the
    /// sensor's sampling and the link's latency (±9 N at 7 Hz on a 20 N/mm arm; the phase
    /// never settled). 0.3 was the best of 1, 0.5, 0.3 and 0.15 over 200 trials of the
    /// model spread (11, 36.5, 52.5 and 45.5 % seated); it costs the identified model's
    /// 10° seating 0.05 s at p95 (1.49 → 1.54 s, 8.3 ms link).
    pub seated_force_gain: f64,
    /// Plug-in, inside the cavity (the nose 5 mm past the chamfer's end): in two-point
    /// contact the torque about the face is the wedge's moment — the right way but only a
    /// few tenths of a N·m — so the tilt yields faster. Outside it stays at 1: a rim
    /// resting on the chamfer turns the compliance the wrong way.
    pub inside_tilt: GainPast,
    /// Plug-in, once the pins are in their sleeves: the tilt compliance yields to the
    /// torque about the sleeves' centre of grip, not the face centre
    /// (`PlugController::tilt_torque_nm`). The Type 2 layout puts five Ø6 mm sleeves (PE,
    /// N, L1 at the centre's height, L2 and L3 14 mm below it) under two Ø3 mm signal
    /// sleeves (PP, CP, 13 mm above); gripping 6 N and 2 N each (the simulator's nominal
    /// socket) their centre is (6·(−28) + 2·26)/34 = −3.4 mm. From the PE's nominal 12 mm
    /// to 22 mm, where the CP's grip has built up. Over the model spread (1,000 trials,
    /// seed 1) −2, −3, −3.4, −3.5 and −4 mm seated 97.2, 97.7, 97.8, 97.7 and 97.5 %,
    /// against 94.5 % about the face centre.
    pub grip_centre: GripCentre,
    /// Plug-in, in the cavity before the pins: a compliance that only yields to force
    /// leaves the nose resting on the cavity's wall, as far off the centre as the nose's
    /// clearance lets it — in a loose inlet more than a pin can be caught from (its
    /// sleeve's clearance, the tip's rounding and the sleeve's chamfer: about 1.7 mm in
    /// the simulator's socket), so the pins stub on the face between their sleeves. One
    /// sweep of 4 mm on from the wall, twice the loosest plausible clearance (2 mm), passes
    /// the pins over their sleeves whatever the clearance, and ends on the opposite wall,
    /// pressed for at most 0.2 s with the sideways damping's 2 000 N·s/m × 20 mm/s = 40 N.
    /// Over the model spread (1,000 trials, seeds 1-3) the improved mode went from 97.8,
    /// 98.8 and 97.3 % to 98.8, 99.9 and 99.0 %; 2 mm at 10 mm/s and 3 mm at 5 mm/s did
    /// about half as well, and sweeping only once the insertion had also stalled seated
    /// fewer (`docs/measurements.md`, "Off the cavity's wall").
    pub wall_centring: CentringMove,
    /// 2 mm before the first pin (PE) meets its sleeve: pins in their sleeves hold the yaw
    /// stiffly (≈ 170 N·m/rad), so at full gain the yaw loop rings with the sensor's
    /// latency; at 0.3 its rate is like the seated tilt's.
    pub pinned_yaw: GainPast,
    /// Plug-in: arrive gently, so the latch and the floor are not hit hard (without it
    /// the impact alone peaks above 100 N).
    pub seating_zone: SeatingZone,
    /// Plug-in: slow down while wedged.
    pub wedge_torque: TorqueBand,
    /// Plug-in: the wedge slowdown reacts to a torque that reaches the loop one sensor
    /// frame late, so after the first contact insertion is slow enough for that frame.
    pub contact_speed: ContactSpeed,
    /// Plug-in: an attempt that stopped going deeper gives up
    /// ([`super::ControlFault::NoProgress`]) and the caller backs off and retries, rather
    /// than holding the reference force against a wedge for the whole phase budget. The
    /// window is longer than a wedge that is still creeping out takes to gain a
    /// millimetre, and than the spiral search needs to reach the chamfer from 5 mm off.
    pub no_progress: NoProgress,
    /// Plug-in: a tilt turned more than 15° from the attempt's start — past the largest
    /// the camera can be off by, 10° about each axis (14.1° together) — cannot be a turn
    /// towards the socket: a rim resting on the chamfer's far edge turns the compliance
    /// the wrong way (from 8° to 30° in 2.5 s, 4 mm off: `docs/simulator-model.md`,
    /// "contact→seated"). Below 20 mm of measured depth, the cavity before the pins (at
    /// the mouth the measured depth reads up to 9 mm more than the true one when the
    /// estimate is 4 mm and 8° off). Giving up there instead of on no progress took the
    /// full envelope's contact→seated p95 on the identified model from 10.5 to 7.5 s,
    /// the spread's success unchanged; at 12°, 7.0 s and 0.2 % fewer seated.
    pub turned_away: TurnedAway,
    /// Plug-out: a plug held harder than `F_ref` is pulled harder, as people do, up to the
    /// strongest pull of the paper's Table I (90.1 N). The paper's force-tracking law
    /// pulls with exactly 75.6 N, the people's mean; a socket that needs more — the
    /// identified model needs 80.0 N pulled straight — never comes out.
    pub stuck_pull: StuckPull,
    /// Plug-in: a plug that stopped near full depth is pressed harder once before the
    /// phase may end, as people push harder than the robot's `F_ref` (Table I: 81.6 N on
    /// average, up to 103.7 N). Some plausible sockets need more than 75.6 N pushed
    /// straight (their grips and latch), and a plug held short by them reads as seated
    /// through the arm's give. Up to the same 90.1 N as the stuck pull, so the peak
    /// stays below the 100 N the improved mode is held to.
    pub seating_press: SeatingPress,
}

/// The improved mode's tuning.
pub(super) const IMPROVED: ImprovedTuning = ImprovedTuning {
    search_blocked_speed_m_s: 0.002,
    search_not_near_seated_m: 0.005,
    force_ramp_n_s: 250.0,
    seated_zone_m: 0.001,
    seated_tilt_gain: 0.2,
    seated_force_gain: 0.3,
    inside_tilt: GainPast {
        depth_m: 0.008,
        gain: 2.0,
    },
    grip_centre: GripCentre {
        y_m: -0.0034,
        from_depth_m: 0.012,
        full_depth_m: 0.022,
    },
    wall_centring: CentringMove {
        from_depth_m: 0.005,
        to_depth_m: 0.020,
        wall_force_n: 5.0,
        released_force_n: 1.5,
        travel_m: 0.004,
        speed_m_s: 0.02,
    },
    pinned_yaw: GainPast {
        depth_m: 0.010,
        gain: 0.3,
    },
    seating_zone: SeatingZone {
        length_m: 0.005,
        speed_m_s: 0.015,
    },
    wedge_torque: TorqueBand {
        slow_above_nm: 2.0,
        stop_at_nm: 8.0,
    },
    contact_speed: ContactSpeed {
        felt_above_n: 5.0,
        max_m_s: 0.025,
    },
    no_progress: NoProgress {
        window_s: 3.0,
        min_gain_m: 0.001,
    },
    turned_away: TurnedAway {
        max_turn_rad: 15.0 * std::f64::consts::PI / 180.0,
        below_depth_m: 0.020,
    },
    stuck_pull: StuckPull {
        after_s: 0.3,
        min_gain_m: 0.0005,
        ramp_n_s: 20.0,
        max_n: 90.1,
    },
    seating_press: SeatingPress {
        after_s: 0.2,
        min_gain_m: 0.0005,
        ramp_n_s: 50.0,
        max_n: 90.1,
        hold_s: 0.1,
    },
};
