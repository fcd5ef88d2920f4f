//! The plant's actuator input, what every law outputs and every disturbance adds to.

/// Actuator input `u = [F, tau]`: translational force [N] and torque [N m].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Input {
    /// Force F [N].
    pub force: f64,
    /// Torque tau [N m].
    pub torque: f64,
}
