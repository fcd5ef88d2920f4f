//! One robot: its true plant, its disturbance and its controller, advanced in time that the
//! caller passes in. The vehicle-sim process and the simulation world both drive this.

use crate::controller::{
    ControlOutput, Controller, ControllerKind, NominalParams, StaGains, Target,
};
use crate::disturbance::Disturbance;
use crate::plant::{Input, PlantParams, State, Unicycle};
use nalgebra::Vector4;

/// Everything needed to build a [`Vehicle`].
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleConfig {
    /// True plant parameters.
    pub plant: PlantParams,
    /// Parameters the controller assumes.
    pub nominal: NominalParams,
    /// Sliding gain lambda per axis.
    pub lambda: [f64; 2],
    /// Super-twisting gains.
    pub gains: StaGains,
    /// How the super-twisting law is discretised (`sta` or `implicit-sta`).
    pub controller: ControllerKind,
    /// The `stock-rover` law's follow gain `FOLL_POS_P` [1/s] (ArduPilot's default 0.1;
    /// unused by the super-twisting controllers).
    pub follow_gain: f64,
    /// Input disturbance.
    pub disturbance: Disturbance,
    /// State at t = 0.
    pub initial: State,
}

/// A robot that computes its control from a target and advances its plant.
#[derive(Debug, Clone)]
pub struct Vehicle {
    plant: Unicycle,
    controller: Controller,
    disturbance: Disturbance,
    state: State,
    input: Input,
    last: ControlOutput,
}

impl Vehicle {
    /// A vehicle at its initial state with the controller's integral state at zero.
    pub fn new(cfg: &VehicleConfig) -> Self {
        let mut controller =
            Controller::with_kind(cfg.nominal, cfg.lambda, cfg.gains, cfg.controller);
        controller.stock.params.pos_p = cfg.follow_gain;
        Self {
            plant: Unicycle::new(cfg.plant),
            controller,
            disturbance: cfg.disturbance.clone(),
            state: cfg.initial,
            input: Input::default(),
            last: ControlOutput::default(),
        }
    }

    /// Computes the control for `target` from the current state; the input is then held until
    /// the next call. `dt` is the control period (the step of nu's integration).
    pub fn control(&mut self, target: &Target, dt: f64) -> ControlOutput {
        self.last = self.controller.step(&self.state, target, dt);
        self.input = self.last.input;
        self.last
    }

    /// [`Self::control`] for one of GUIDED's signed-speed forms (a stock Rover profile's speed
    /// and turn rate or heading, [`Controller::step_drive`]).
    pub fn control_drive(
        &mut self,
        speed: f64,
        turn: crate::stock_law::DriveTurn,
        dt: f64,
    ) -> ControlOutput {
        self.last = self.controller.step_drive(&self.state, speed, turn, dt);
        self.input = self.last.input;
        self.last
    }

    /// Advances the plant from `t` to `t + dt` with the held input (one RK4 step).
    pub fn advance(&mut self, t: f64, dt: f64) {
        self.state = self
            .plant
            .rk4_step(&self.state, self.input, &self.disturbance, t, dt);
    }

    /// [`Self::advance`] with the disturbance at the step's stage times given
    /// (`Unicycle::stage_disturbances` of [`Self::disturbance`]), for many vehicles sharing one
    /// disturbance: the same result.
    pub fn advance_with(&mut self, d: [Input; 3], dt: f64) {
        self.state = self.plant.rk4_step_with(&self.state, self.input, d, dt);
    }

    /// The input disturbance.
    pub fn disturbance(&self) -> &Disturbance {
        &self.disturbance
    }

    /// `control` then `advance`: one full step at time `t`.
    pub fn step(&mut self, t: f64, dt: f64, target: &Target) -> ControlOutput {
        let out = self.control(target, dt);
        self.advance(t, dt);
        out
    }

    /// The true plant state.
    pub fn state(&self) -> &State {
        &self.state
    }

    /// `zeta = [x, y, dx/dt, dy/dt]` of the current state (eq. 3).
    pub fn zeta(&self) -> Vector4<f64> {
        self.state.zeta(self.plant.params.hand)
    }

    /// The outputs of the last control step.
    pub fn last_control(&self) -> &ControlOutput {
        &self.last
    }

    /// The controller, to read its gains and nominal parameters.
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// The controller, to tune it while running (the parameter protocol): a change takes
    /// effect at the next control step.
    pub fn controller_mut(&mut self) -> &mut Controller {
        &mut self.controller
    }

    /// Puts the plant back in state `s` (a step the runtime refused, see
    /// `VehicleRuntime::step`).
    pub fn restore(&mut self, s: State) {
        self.state = s;
    }

    /// Disarmed: zero input and the brakes on. Speed and turn rate drop to zero and the plant
    /// is not advanced, so neither the input nor the disturbance can move it (a braked robot
    /// standing on its wheels). The controller's integral state is cleared, so that arming
    /// again starts it afresh instead of from what it had wound up before.
    pub fn brake(&mut self) {
        self.state.v = 0.0;
        self.state.w = 0.0;
        self.input = Input::default();
        self.last = ControlOutput::default();
        self.controller.reset();
    }
}
