//! Network widths (`Config`), their presets, and the parameter names and shapes they imply.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Errors reading or writing a model config file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read or written.
    #[error("model config {path}: {source}")]
    Io {
        /// The config file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is not a valid config.
    #[error("model config {path}: {source}")]
    Json {
        /// The config file.
        path: PathBuf,
        /// The underlying error.
        source: serde_json::Error,
    },
    /// The widths are inconsistent (zero, or not divisible by the GroupNorm groups).
    #[error("model config is invalid: {0}")]
    Invalid(String),
}

/// Network widths and sizes; saved as JSON beside every weights file we ship.
///
/// Field names follow the release's module names, so a field says which tensors it sizes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Points per cloud (observed and prior alike); the heads' `conv_p` spans twice this.
    pub num_points: usize,
    /// Neighbours per point in every HS-layer and ORL (the point itself excluded).
    pub neighbors: usize,
    /// Support directions per kernel in the HS-layers.
    pub supports: usize,
    /// `feat_net.p_mat.conv1` output channels.
    pub p_mat_conv1: usize,
    /// `feat_net.p_mat.conv2` output channels.
    pub p_mat_conv2: usize,
    /// `feat_net.p_mat.conv3` output channels (max-pooled over points).
    pub p_mat_conv3: usize,
    /// `feat_net.p_mat.fc1` output width.
    pub p_mat_fc1: usize,
    /// `feat_net.p_mat.fc2` output width.
    pub p_mat_fc2: usize,
    /// `feat_net.hs_conv_1` kernels: the per-point feature width `f` (and the side of
    /// the feature matrices `M_r`, `M_ts`).
    pub hs_conv_1: usize,
    /// `feat_net.f_mat.conv1` (HS-layer) output channels.
    pub f_mat_conv1: usize,
    /// `feat_net.f_mat.conv2` (HS-layer) output channels.
    pub f_mat_conv2: usize,
    /// `feat_net.f_mat.conv3` output channels (max-pooled over points).
    pub f_mat_conv3: usize,
    /// `feat_net.f_mat.fc1` output width.
    pub f_mat_fc1: usize,
    /// `feat_net.f_mat.fc2` output width.
    pub f_mat_fc2: usize,
    /// `feat_net.hs_conv_2` (HS-layer) output channels.
    pub hs_conv_2: usize,
    /// `feat_net.conv3` output channels.
    pub conv3: usize,
    /// `feat_net.conv4` output channels: the global feature `g`.
    pub conv4: usize,
    /// Hidden width of every head (`layers.0`, `layers.3`).
    pub head_dim: usize,
    /// GroupNorm groups in the heads.
    pub head_groups: usize,
    /// GroupNorm epsilon (PyTorch's default).
    pub gn_eps: f64,
}

impl Config {
    /// The release's exact widths (loads `real275_model.pth` and the parity fixture).
    pub fn paper() -> Config {
        Config {
            num_points: 512,
            neighbors: 10,
            supports: 7,
            p_mat_conv1: 64,
            p_mat_conv2: 128,
            p_mat_conv3: 1024,
            p_mat_fc1: 512,
            p_mat_fc2: 256,
            hs_conv_1: 64,
            f_mat_conv1: 64,
            f_mat_conv2: 128,
            f_mat_conv3: 1024,
            f_mat_fc1: 512,
            f_mat_fc2: 256,
            hs_conv_2: 128,
            conv3: 512,
            conv4: 1024,
            head_dim: 256,
            head_groups: 32,
            gn_eps: 1e-5,
        }
    }

    /// Narrow widths for fast CPU inference: a quarter of the channels almost everywhere
    /// and a quarter of the points (kNN cost grows with the square of the points, and at
    /// 128 points per cloud four steps fit in 10 ms per detection here).
    pub fn compact() -> Config {
        Config {
            num_points: 128,
            neighbors: 10,
            supports: 7,
            p_mat_conv1: 32,
            p_mat_conv2: 64,
            p_mat_conv3: 128,
            p_mat_fc1: 128,
            p_mat_fc2: 64,
            hs_conv_1: 32,
            f_mat_conv1: 32,
            f_mat_conv2: 64,
            f_mat_conv3: 128,
            f_mat_fc1: 128,
            f_mat_fc2: 64,
            hs_conv_2: 64,
            conv3: 128,
            conv4: 256,
            head_dim: 64,
            head_groups: 8,
            gn_eps: 1e-5,
        }
    }

    /// Number of observed (and of prior) points per cloud the heads were built for.
    pub fn num_points(&self) -> usize {
        self.num_points
    }

    /// Channels each head's first conv sees: `[g ; f]` (the size head adds 3 more).
    pub fn head_in(&self) -> usize {
        self.conv4 + self.hs_conv_1
    }

    /// Checks the constraints the network relies on.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let widths = [
            ("num_points", self.num_points),
            ("supports", self.supports),
            ("p_mat_conv1", self.p_mat_conv1),
            ("p_mat_conv2", self.p_mat_conv2),
            ("p_mat_conv3", self.p_mat_conv3),
            ("p_mat_fc1", self.p_mat_fc1),
            ("p_mat_fc2", self.p_mat_fc2),
            ("hs_conv_1", self.hs_conv_1),
            ("f_mat_conv1", self.f_mat_conv1),
            ("f_mat_conv2", self.f_mat_conv2),
            ("f_mat_conv3", self.f_mat_conv3),
            ("f_mat_fc1", self.f_mat_fc1),
            ("f_mat_fc2", self.f_mat_fc2),
            ("hs_conv_2", self.hs_conv_2),
            ("conv3", self.conv3),
            ("conv4", self.conv4),
            ("head_dim", self.head_dim),
            ("head_groups", self.head_groups),
        ];
        if let Some((name, _)) = widths.iter().find(|(_, w)| *w == 0 || *w > 1 << 16) {
            return Err(ConfigError::Invalid(format!("{name} must be in 1..=65536")));
        }
        if self.neighbors == 0 || self.neighbors > 64 || self.neighbors >= self.num_points {
            return Err(ConfigError::Invalid(format!(
                "neighbors ({}) must be in 1..=64 and below num_points ({})",
                self.neighbors, self.num_points
            )));
        }
        if !self.head_dim.is_multiple_of(self.head_groups) {
            return Err(ConfigError::Invalid(format!(
                "head_dim ({}) is not divisible by head_groups ({})",
                self.head_dim, self.head_groups
            )));
        }
        if !(self.gn_eps > 0.0 && self.gn_eps.is_finite()) {
            return Err(ConfigError::Invalid("gn_eps must be positive".into()));
        }
        Ok(())
    }

    /// The config file that belongs to a weights file: `<stem>.json` in the same folder.
    pub fn path_beside(weights: &Path) -> PathBuf {
        weights.with_extension("json")
    }

    /// Reads `<stem>.json` next to a weights file; the paper preset when there is none
    /// (the release's checkpoints ship without one).
    pub fn load_beside(weights: &Path) -> Result<Config, ConfigError> {
        let path = Self::path_beside(weights);
        if !path.exists() {
            return Ok(Config::paper());
        }
        Self::load(&path)
    }

    /// Reads a config JSON file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let cfg: Config = serde_json::from_str(&text).map_err(|source| ConfigError::Json {
            path: path.to_path_buf(),
            source,
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Writes this config as pretty JSON.
    pub fn save(&self, path: &Path) -> Result<(), ConfigError> {
        let text = serde_json::to_string_pretty(self).expect("a Config always serializes");
        std::fs::write(path, text + "\n").map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Every parameter the network owns, by the release's state-dict name, with its shape,
    /// in the release's order.
    pub fn parameter_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let mut out: Vec<(String, Vec<usize>)> = Vec::new();
        let mut add = |name: String, shape: &[usize]| out.push((name, shape.to_vec()));
        let conv = |add: &mut dyn FnMut(String, &[usize]), p: &str, o: usize, i: usize, bias: bool| {
            add(format!("{p}.weight"), &[o, i, 1]);
            if bias {
                add(format!("{p}.bias"), &[o]);
            }
        };
        let linear = |add: &mut dyn FnMut(String, &[usize]), p: &str, o: usize, i: usize| {
            add(format!("{p}.weight"), &[o, i]);
            add(format!("{p}.bias"), &[o]);
        };
        let s = self.supports;
        let hs = |add: &mut dyn FnMut(String, &[usize]), p: &str, i: usize, o: usize| {
            add(format!("{p}.weights"), &[i, (s + 1) * o]);
            add(format!("{p}.bias"), &[(s + 1) * o]);
            add(format!("{p}.directions"), &[3, s * o]);
            add(format!("{p}.STE_layer.weight"), &[o, i, 1]);
            add(format!("{p}.conv2.weight"), &[o, 2 * o, 1]);
        };
        let f = self.hs_conv_1;
        conv(&mut add, "feat_net.p_mat.conv1", self.p_mat_conv1, 3, true);
        conv(&mut add, "feat_net.p_mat.conv2", self.p_mat_conv2, self.p_mat_conv1, true);
        conv(&mut add, "feat_net.p_mat.conv3", self.p_mat_conv3, self.p_mat_conv2, true);
        linear(&mut add, "feat_net.p_mat.fc1", self.p_mat_fc1, self.p_mat_conv3);
        linear(&mut add, "feat_net.p_mat.fc2", self.p_mat_fc2, self.p_mat_fc1);
        linear(&mut add, "feat_net.p_mat.fc3", 9, self.p_mat_fc2);
        add("feat_net.hs_conv_1.directions".into(), &[3, s * f]);
        add("feat_net.hs_conv_1.STE_layer.weight".into(), &[f, 3, 1]);
        add("feat_net.hs_conv_1.conv2.weight".into(), &[f, 2 * f, 1]);
        hs(&mut add, "feat_net.hs_conv_2", f, self.hs_conv_2);
        conv(&mut add, "feat_net.conv3", self.conv3, self.hs_conv_2, true);
        conv(&mut add, "feat_net.conv4", self.conv4, self.conv3, true);
        hs(&mut add, "feat_net.f_mat.conv1", f, self.f_mat_conv1);
        hs(&mut add, "feat_net.f_mat.conv2", self.f_mat_conv1, self.f_mat_conv2);
        conv(&mut add, "feat_net.f_mat.conv3", self.f_mat_conv3, self.f_mat_conv2, true);
        linear(&mut add, "feat_net.f_mat.fc1", self.f_mat_fc1, self.f_mat_conv3);
        linear(&mut add, "feat_net.f_mat.fc2", self.f_mat_fc2, self.f_mat_fc1);
        linear(&mut add, "feat_net.f_mat.fc3", f * f, self.f_mat_fc2);
        linear(&mut add, "feat_net.f_mat.fc4", f * f, self.f_mat_fc2);
        let d = self.head_dim;
        for (head, c_in) in [
            ("rot_head.rot_head_x", self.head_in()),
            ("rot_head.rot_head_y", self.head_in()),
            ("ts_head.head_t", self.head_in()),
            ("ts_head.head_s", self.head_in() + 3),
        ] {
            conv(&mut add, &format!("{head}.layers.0"), d, c_in, true);
            add(format!("{head}.layers.1.weight"), &[d]);
            add(format!("{head}.layers.1.bias"), &[d]);
            conv(&mut add, &format!("{head}.layers.3"), d, d, true);
            add(format!("{head}.layers.4.weight"), &[d]);
            add(format!("{head}.layers.4.bias"), &[d]);
            conv(&mut add, &format!("{head}.neck.0"), 3, d, true);
            conv(&mut add, &format!("{head}.conv_p"), 1, 2 * self.num_points, true);
        }
        out
    }

    /// Number of f32 parameters (weights file size without headers, divided by 4).
    pub fn num_parameters(&self) -> usize {
        self.parameter_shapes()
            .iter()
            .map(|(_, s)| s.iter().product::<usize>())
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compact_fits_ten_megabytes() {
        assert!(Config::compact().num_parameters() * 4 <= 10_000_000);
        Config::compact().validate().unwrap();
        Config::paper().validate().unwrap();
    }

    #[test]
    fn json_round_trip_and_fallback() {
        let dir = tempfile::tempdir().unwrap();
        let weights = dir.path().join("net.safetensors");
        assert_eq!(Config::load_beside(&weights).unwrap(), Config::paper());
        Config::compact().save(&Config::path_beside(&weights)).unwrap();
        assert_eq!(Config::load_beside(&weights).unwrap(), Config::compact());
        std::fs::write(Config::path_beside(&weights), "{\"num_points\": 3}").unwrap();
        assert!(Config::load_beside(&weights).is_err());
    }
}
