//! Fusion (paper section 3.2): from the relative poses of N retrieved map
//! images to the query's absolute pose, on the CPU.
//!
//! - Translation ([`translation`]): each pair of rays `(C_j, dt_j)`
//!   is triangulated (least squares) into a hypothesis; every ray votes for a
//!   hypothesis `X` when the angle between `X - C_j` and `dt_j` is under the
//!   threshold. Rays are directions: a point behind a camera gets no vote from
//!   it. Most votes wins; tied hypotheses are averaged.
//! - Rotation ([`rotation`]): `N` hypotheses `R_j dR_j`; each one's consensus
//!   is the others within the threshold; most wins; tied hypotheses are fused
//!   by L1 rotation averaging (Weiszfeld on SO(3), to convergence).
//!
//! [`Compat::Matlab`] reproduces the authors' MATLAB code instead: rays as
//! lines (`|cos|`), the angle test `2 acos(|cos|) < threshold` (in effect half
//! the threshold), only the rays outside the pair vote, and tied rotations
//! take the normalised, sign-aligned quaternion mean (their L1 loop stops
//! after one pass).

pub mod rotation;
pub mod translation;

use crate::geometry::{Pose, Rot, Vec3};

/// One retrieved map image and the predicted relative pose of the query.
#[derive(Clone, Copy, Debug)]
pub struct Neighbour {
    /// The map image's camera-to-world pose.
    pub pose: Pose,
    /// `dR = R_map^T R_query`.
    pub relative_rotation: Rot,
    /// `C_query - C_map` in the world frame; only its direction is used.
    /// Zero where the pair gives a rotation only (a two-view pose without
    /// baseline or of a plane): it then votes on rotation, not translation.
    pub relative_translation: Vec3,
}

impl Neighbour {
    /// A retrieved map image with a full relative pose of the query.
    pub fn new(map_pose: Pose, relative_rotation: Rot, relative_translation: Vec3) -> Self {
        Neighbour { pose: map_pose, relative_rotation, relative_translation }
    }

    /// A map image whose pair gave the relative rotation only.
    pub fn rotation_only(map_pose: Pose, relative_rotation: Rot) -> Self {
        Neighbour { pose: map_pose, relative_rotation, relative_translation: Vec3::zeros() }
    }

    /// Does it carry a translation direction?
    pub fn has_direction(&self) -> bool {
        self.relative_translation.norm() > 1e-12
    }
}

/// Which fusion rules to follow.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Compat {
    /// The paper's rules, rays as directions (default).
    #[default]
    Paper,
    /// The authors' MATLAB behaviour, for comparison with published figures.
    Matlab,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FusionOptions {
    /// Use at most this many neighbours (the first ones: best retrieved first).
    pub neighbours: usize,
    /// Vote threshold for translation rays, degrees.
    pub translation_threshold_deg: f64,
    /// Consensus threshold for rotations, degrees.
    pub rotation_threshold_deg: f64,
    pub compat: Compat,
}

impl Default for FusionOptions {
    fn default() -> Self {
        FusionOptions { neighbours: 5, translation_threshold_deg: 20.0, rotation_threshold_deg: 20.0, compat: Compat::Paper }
    }
}

/// Why a stage did not use its vote.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fallback {
    /// Fewer than two usable rays or rotations.
    TooFewNeighbours,
    /// Every pair of rays was (near) parallel: no triangulation.
    ParallelRays,
    /// No hypothesis got a single vote.
    NoVotes,
}

impl Fallback {
    pub fn name(&self) -> &'static str {
        match self {
            Fallback::TooFewNeighbours => "too_few_neighbours",
            Fallback::ParallelRays => "parallel_rays",
            Fallback::NoVotes => "no_votes",
        }
    }
}

/// The fused pose and how much the neighbours agreed on it.
#[derive(Clone, Copy, Debug)]
pub struct Fused {
    pub pose: Pose,
    /// Votes of the winning translation hypothesis (0 on fallback).
    pub translation_inliers: usize,
    /// Size of the winning rotation's consensus set (0 on fallback).
    pub rotation_inliers: usize,
    /// RMS distance of the tied winning translation hypotheses from the
    /// result, metres (0 when one hypothesis won outright).
    pub translation_spread: f64,
    /// RMS angle of the tied winning rotation hypotheses from the result, degrees.
    pub rotation_spread_deg: f64,
    /// Set where translation fell back to the best-ranked usable neighbour's centre.
    pub translation_fallback: Option<Fallback>,
    /// Set where rotation had fewer than two hypotheses (it takes the one
    /// there is) or no two agreed (it takes the L1 average of all).
    pub rotation_fallback: Option<Fallback>,
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum FusionError {
    #[error("no usable neighbour (none given, or all have non-finite poses or predictions)")]
    NoUsableNeighbours,
}

/// Fuses the first `options.neighbours` neighbours into the query's pose.
/// Neighbours with a non-finite pose or prediction are left out, those
/// without a direction vote on rotation only; a stage that
/// cannot vote falls back to the best-ranked usable neighbour (see
/// [`Fallback`]).
pub fn fuse(neighbours: &[Neighbour], options: &FusionOptions) -> Result<Fused, FusionError> {
    let usable: Vec<&Neighbour> = neighbours.iter().take(options.neighbours).filter(|n| is_finite(n)).collect();
    if usable.is_empty() {
        return Err(FusionError::NoUsableNeighbours);
    }
    let t = translation::fuse(&usable, options);
    let r = rotation::fuse(&usable, options);
    Ok(Fused {
        pose: Pose::new(r.rotation, t.center),
        translation_inliers: t.inliers,
        rotation_inliers: r.inliers,
        translation_spread: t.spread,
        rotation_spread_deg: r.spread_deg,
        translation_fallback: t.fallback,
        rotation_fallback: r.fallback,
    })
}

fn is_finite(n: &Neighbour) -> bool {
    let q = n.pose.rotation.quaternion();
    let dq = n.relative_rotation.quaternion();
    n.pose.center.iter().all(|v| v.is_finite())
        && n.relative_translation.iter().all(|v| v.is_finite())
        && q.coords.iter().all(|v| v.is_finite())
        && dq.coords.iter().all(|v| v.is_finite())
}
