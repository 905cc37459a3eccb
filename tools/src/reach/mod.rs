//! The reach world (`shared/reach-world/README.md`): a Panda reaching task whose camera latents,
//! dynamics (the released action adapter) and noisy candidate policy are defined exactly, so the
//! planner can be run in closed loop and its value measured against the base policy.

pub mod closed_loop;
pub mod demo;
pub mod episode;
pub mod kinematics;
pub mod outcomes;
pub mod policy;
pub mod render;
pub mod rng;
pub mod robot;
