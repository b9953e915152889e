//! The control side: the blocks of the paper's Simulink diagrams (Fig. 7, 11, 14, 17), each a
//! small discrete-time unit stepped at the control period and shared unchanged by the closed
//! loop, the Python API and the FMUs, and the gain design they are built on (pole placement:
//! KNV in general, the closed form for the pendulum's structure for its observers).

pub mod design;
pub mod estimator;
pub mod feedback;
pub mod observer_lanes;
pub mod place;
pub mod reference;
pub mod sensor;
pub mod structural;
pub mod swing_up;

pub use estimator::{
    Ekf, EkfConfig, Estimator, EstimatorConfig, EstimatorError, EstimatorKind, LinearObserver,
    NonlinearObserver,
};
pub use feedback::{StateFeedback, StateFeedbackConfig};
pub use reference::{ReferenceConfig, ReferenceGenerator};
pub use sensor::{Sensor, SensorConfig};
pub use swing_up::{Mode, SwingUp, SwingUpConfig};
