//! The environment layer: the vectorised environment over `sitl`'s physics ([`vec_env`]), the
//! tasks it flies (`task`: hover and gates, each with its starts, reward and termination), the
//! courses flown ([`course`]), the rewards of the seed paper and the shaped and hover variants
//! ([`reward`]), the gate events an evaluation records ([`events`]), and the evaluation of
//! exported policies ([`eval`]).
//!
//! Owns the episode rules (seed paper sec. 3.2 and 4.2: tau_max per checkpoint, crash and
//! timeout end the attempt, restart from a random checkpoint), observations for the actor and
//! the centralised critic, and what an evaluation counts. Does not own physics (`sitl`),
//! gates and worlds (`mission`), the observation layout and action mapping
//! (`autopilot::contract`), or learning (`rl`).

pub mod course;
pub mod eval;
pub mod events;
pub mod reward;
mod task;
pub mod vec_env;

pub use vec_env::{
    CRITIC_DIM, CRITIC_EXTRA, EnvError, EpisodeEnd, GateEvent, GateEventKind, ResetMode, VecEnv,
};
