//! Why the TCU could not be built from its parameters.

use crate::model::ParamError;
use crate::solver::SolverError;

/// A parameter of the plant, the solver or the strategy that does not hold;
/// the message names the config key (`driveline.*`, `solver.*`, `strategy.*`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TcuError {
    #[error("driveline.{0}")]
    Plant(#[from] ParamError),
    #[error("solver.{0}")]
    Solver(#[from] SolverError),
    #[error("{field}: {problem}")]
    Strategy { field: String, problem: String },
}

impl TcuError {
    pub(crate) fn strategy(field: impl Into<String>, problem: impl Into<String>) -> Self {
        Self::Strategy {
            field: field.into(),
            problem: problem.into(),
        }
    }
}
