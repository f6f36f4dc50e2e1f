//! The fixed-size samples the nodes publish, one stream per type.

use crate::experiment::nodes::{ControllerNode, PlantNode};
use crate::experiment::scenario::ProfileCursor;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};

/// What the plant did in one step, as it publishes it. SI units.
#[repr(C)]
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    Serialize,
    Deserialize,
    ZeroCopySend,
    schemars::JsonSchema,
)]
#[type_name("ifoc::PlantSample")]
pub struct PlantSample {
    /// Step counter: 0 for the first sample of a run, then one more per step.
    pub seq: u64,
    /// Simulated time (s).
    pub t: f64,
    /// q-axis rotor flux x1 (Wb).
    pub x1: f64,
    /// d-axis rotor flux x2 (Wb).
    pub x2: f64,
    /// Rotor speed w (rad/s).
    pub w: f64,
    /// Load torque T_m (N·m).
    pub t_m: f64,
    /// Electrical torque T_e (N·m).
    pub t_e: f64,
    /// Slip frequency applied (rad/s).
    pub u1: f64,
    /// d-axis current applied (A).
    pub u2: f64,
    /// q-axis current applied (A).
    pub u3: f64,
    /// Steps that missed their real-time deadline so far.
    pub overruns: u64,
    /// [`ifoc_protocol::NodeState`] as `u8` (`NodeState::try_from` reads it back).
    pub state: u8,
    /// [`ifoc_protocol::FaultCode`] as `u8` (`FaultCode::try_from` reads it back).
    pub fault: u8,
}

/// What the controller did in one step, as it publishes it. SI units.
#[repr(C)]
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Default,
    Serialize,
    Deserialize,
    ZeroCopySend,
    schemars::JsonSchema,
)]
#[type_name("ifoc::ControllerSample")]
pub struct ControllerSample {
    /// Step counter: 0 for the first sample of a run, then one more per step.
    pub seq: u64,
    /// Simulated time (s).
    pub t: f64,
    /// Speed the controller measured, from the last feedback (rad/s).
    pub w_meas: f64,
    /// Speed reference w_ref (rad/s).
    pub w_ref: f64,
    /// PI integral state ∫(w_ref − w) dt (rad).
    pub integral: f64,
    /// Slip frequency sent (rad/s).
    pub u1: f64,
    /// d-axis current sent (A).
    pub u2: f64,
    /// q-axis current sent (A).
    pub u3: f64,
    /// The controller's estimate ĉ1 of the inverse rotor time constant c1 (1/s). The controller
    /// never knows c1 itself; the rig turns this into κ = ĉ1 / c1
    /// ([`TraceOptions::c1`](super::TraceOptions::c1)).
    pub c1_hat: f64,
    /// Steps that missed their real-time deadline so far.
    pub overruns: u64,
    /// [`ifoc_protocol::NodeState`] as `u8` (`NodeState::try_from` reads it back).
    pub state: u8,
    /// [`ifoc_protocol::FaultCode`] as `u8` (`FaultCode::try_from` reads it back).
    pub fault: u8,
}

impl PlantSample {
    /// The plant's sample at `t`, before its step from `t` (`seq` 0: the publisher sets it):
    /// state, inputs and status copied; load and electrical torque left for
    /// [`PlantSample::complete`].
    pub fn snapshot(node: &PlantNode, t: f64, overruns: u64) -> PlantSample {
        let x = node.motor().state;
        let u = *node.applied();
        let (state, fault) = node.status();
        PlantSample {
            seq: 0,
            t,
            x1: x.x1,
            x2: x.x2,
            w: x.w,
            t_m: 0.0,
            t_e: 0.0,
            u1: u.u1,
            u2: u.u2,
            u3: u.u3,
            overruns,
            state: state as u8,
            fault: fault as u8,
        }
    }

    /// Fills in a snapshot's load (from the profile at its time) and electrical torque.
    pub fn complete(&mut self, node: &PlantNode, cursor: &mut ProfileCursor) {
        let x = ifoc_plant::MotorState {
            x1: self.x1,
            x2: self.x2,
            w: self.w,
        };
        let u = ifoc_plant::MotorInputs {
            u1: self.u1,
            u2: self.u2,
            u3: self.u3,
        };
        self.t_m = node.load_at(self.t, cursor);
        self.t_e = ifoc_plant::electrical_torque(&node.motor().params, &x, &u);
    }

    /// The plant's complete sample at `t`.
    pub fn of(node: &PlantNode, t: f64, overruns: u64, cursor: &mut ProfileCursor) -> PlantSample {
        let mut s = PlantSample::snapshot(node, t, overruns);
        s.complete(node, cursor);
        s
    }
}

impl ControllerSample {
    /// The controller's sample `seq` at `t`, after its period at `t`.
    pub fn of(node: &ControllerNode, t: f64, seq: u64, overruns: u64) -> ControllerSample {
        let c = node.last_command();
        let (state, fault) = node.status();
        ControllerSample {
            seq,
            t,
            w_meas: node.speed(),
            w_ref: node.w_ref(),
            integral: node.ifoc().integral(),
            u1: c.slip,
            u2: c.i_d,
            u3: c.i_q,
            c1_hat: node.c1_hat(),
            overruns,
            state: state as u8,
            fault: fault as u8,
        }
    }
}

/// A sample type that travels as telemetry: one stream per type.
pub trait TelemetrySample: Copy + core::fmt::Debug + ZeroCopySend + Serialize + 'static {
    /// The stream's name: the last part of the service name and the MCAP topic.
    const STREAM: &'static str;
    /// The MCAP schema name.
    const SCHEMA_NAME: &'static str;
    /// The sample as a ROS 2 message definition (the MCAP schema, encoding `ros2msg`): the
    /// struct's fields in order, which is how CDR lays them out.
    const MSG_SCHEMA: &'static str;
    /// The step counter.
    fn seq(&self) -> u64;
    /// Simulated time (s).
    fn t(&self) -> f64;
}

impl TelemetrySample for PlantSample {
    const STREAM: &'static str = "plant";
    const SCHEMA_NAME: &'static str = "ifoc_msgs/msg/PlantSample";
    const MSG_SCHEMA: &'static str = "\
# What the plant emulator did in one step. SI units.
uint64 seq      # step counter
float64 t       # simulated time (s)
float64 x1      # q-axis rotor flux (Wb)
float64 x2      # d-axis rotor flux (Wb)
float64 w       # rotor speed (rad/s)
float64 t_m     # load torque (N m)
float64 t_e     # electrical torque (N m)
float64 u1      # slip frequency applied (rad/s)
float64 u2      # d-axis current applied (A)
float64 u3      # q-axis current applied (A)
uint64 overruns # missed deadlines so far
uint8 state     # 0 init, 1 ready, 2 running, 3 fault, 4 safe stop
uint8 fault     # 0 none, 1 command timeout, 2 feedback timeout, 3 E2E, 4 overrun, 5 stopped by rig
";
    fn seq(&self) -> u64 {
        self.seq
    }
    fn t(&self) -> f64 {
        self.t
    }
}

impl TelemetrySample for ControllerSample {
    const STREAM: &'static str = "controller";
    const SCHEMA_NAME: &'static str = "ifoc_msgs/msg/ControllerSample";
    const MSG_SCHEMA: &'static str = "\
# What the controller did in one step. SI units.
uint64 seq      # step counter
float64 t       # simulated time (s)
float64 w_meas  # measured speed (rad/s)
float64 w_ref   # speed reference (rad/s)
float64 integral # PI integral state (rad)
float64 u1      # slip frequency sent (rad/s)
float64 u2      # d-axis current sent (A)
float64 u3      # q-axis current sent (A)
float64 c1_hat  # estimate of c1 (1/s)
uint64 overruns # missed deadlines so far
uint8 state     # 0 init, 1 ready, 2 running, 3 fault, 4 safe stop
uint8 fault     # 0 none, 1 command timeout, 2 feedback timeout, 3 E2E, 4 overrun, 5 stopped by rig
";
    fn seq(&self) -> u64 {
        self.seq
    }
    fn t(&self) -> f64 {
        self.t
    }
}
