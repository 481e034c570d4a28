//! Which update a training loop runs: burn's autodiff or the fast trainer (`trainer` in the TDR and policy
//! settings).

use serde::{Deserialize, Serialize};

use super::default_train_threads;
use crate::params::ParamError;

/// How a trainer runs its update (`trainer` in the TDR and policy settings).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Trainer {
    /// burn's autodiff over the networks' modules (every backend).
    #[default]
    Autodiff,
    /// The update written out by hand for these networks over flat buffers, one ensemble member per core
    /// (`nn::fast`): the same function to float rounding, without autodiff's per-step bookkeeping; the `flex`
    /// CPU backend only.
    Fast,
}

impl Trainer {
    pub fn is_autodiff(&self) -> bool {
        *self == Self::Autodiff
    }

    /// Threads of a training loop with this trainer unless told otherwise: the fast trainer runs its
    /// independent passes side by side, one per core, so it takes every core at any size (docs/results.md has
    /// the figures); the autodiff trainer splits each product, which [`default_train_threads`] decides by size.
    pub fn default_threads(self, batch: usize, hidden: &[usize]) -> usize {
        match self {
            Self::Fast => 0,
            Self::Autodiff => default_train_threads(batch, hidden),
        }
    }

    /// Refuse `fast` on a backend other than `flex` (`field` names the setting).
    pub fn check(self, field: &'static str, backend: &str) -> Result<Self, ParamError> {
        if self == Self::Fast && backend != "flex" {
            return Err(ParamError::new(
                field,
                format!(
                    "the fast trainer runs on the `flex` CPU backend only, this build runs `{backend}`"
                ),
                "use trainer \"autodiff\"",
            ));
        }
        Ok(self)
    }
}

impl std::str::FromStr for Trainer {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "autodiff" => Ok(Self::Autodiff),
            "fast" => Ok(Self::Fast),
            other => Err(format!("`{other}` is not a trainer: use autodiff or fast")),
        }
    }
}
