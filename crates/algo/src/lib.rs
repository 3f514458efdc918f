//! PPO and Constrained PPO (PPO-Lagrangian with gradient, Adam or PID multiplier updates):
//! rollouts on vectorised environments, GAE for reward and cost, clipped updates, checkpoints.
//! (Being built.)

pub mod gae;
pub mod lagrange;
