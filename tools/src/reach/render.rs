//! The reach world's two-view "camera": 16-channel 12 × 20 latent images built from the shipped
//! textures plus analytic blobs (reach-world README, *Camera latents*), patchified in the reference
//! layout (`spatial_size` 4: 15 patches × 256 features per view).

use std::path::Path;

use super::rng::Rng;

/// Latent channels per view.
pub const CHANNELS: usize = 16;
/// Latent image height and width (the SD3 latent of a 96 × 160 image).
pub const HEIGHT: usize = 12;
pub const WIDTH: usize = 20;
/// Patch side (`spatial_size`).
pub const PATCH: usize = 4;
/// Patches per view (3 rows × 5 columns) and features per patch (16 channels × 4 × 4).
pub const PATCHES: usize = (HEIGHT / PATCH) * (WIDTH / PATCH);
pub const FEATURES: usize = CHANNELS * PATCH * PATCH;
/// Floats of one view `[PATCHES][FEATURES]` and of one frame (two views).
pub const VIEW_LATENTS: usize = PATCHES * FEATURES;
pub const FRAME_LATENTS: usize = 2 * VIEW_LATENTS;
/// Standard deviation of the i.i.d. noise added to every element.
pub const NOISE_STD: f64 = 0.05;
/// View names in frame and model order.
pub const VIEWS: [&str; 2] = ["wrist_left", "exterior_1_left"];

const IMAGE: usize = CHANNELS * HEIGHT * WIDTH;

/// What the cameras see: hand position, object position, gripper closedness.
#[derive(Debug, Clone, Copy)]
pub struct Scene {
    pub ee_m: [f64; 3],
    pub object_m: [f64; 3],
    pub gripper: f64,
}

/// The fixed per-view textures `(16, 12, 20)`.
#[derive(Debug, Clone)]
pub struct Textures {
    wrist: Vec<f32>,
    exterior: Vec<f32>,
}

impl Textures {
    /// Loads `wrist_left` and `exterior_1_left` from the shipped safetensors file.
    pub fn load(path: &Path) -> Result<Self, String> {
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let set = safetensors::SafeTensors::deserialize(&bytes)
            .map_err(|e| format!("{}: {e}", path.display()))?;
        let get = |name: &str| -> Result<Vec<f32>, String> {
            let t = set
                .tensor(name)
                .map_err(|e| format!("{}: {name}: {e}", path.display()))?;
            if t.dtype() != safetensors::Dtype::F32 || t.shape() != [CHANNELS, HEIGHT, WIDTH] {
                return Err(format!(
                    "{}: {name} is {:?} {:?}, expected F32 [16, 12, 20]",
                    path.display(),
                    t.dtype(),
                    t.shape()
                ));
            }
            Ok(weaver_checkpoint::tensor::f32s_from_le(t.data()))
        };
        Ok(Self {
            wrist: get("wrist_left")?,
            exterior: get("exterior_1_left")?,
        })
    }

    /// All-zero textures (tests of the analytic terms).
    pub fn zeros() -> Self {
        Self {
            wrist: vec![0.0; IMAGE],
            exterior: vec![0.0; IMAGE],
        }
    }
}

/// Renders frames; owns the two image buffers.
#[derive(Debug, Clone)]
pub struct Renderer {
    textures: Textures,
    image: Vec<f64>,
}

fn blob(image: &mut [f64], ch: usize, cy: f64, cx: f64, sigma: f64, amplitude: f64) {
    for y in 0..HEIGHT {
        for x in 0..WIDTH {
            let r2 = (y as f64 - cy).powi(2) + (x as f64 - cx).powi(2);
            image[(ch * HEIGHT + y) * WIDTH + x] += amplitude * (-r2 / (2.0 * sigma * sigma)).exp();
        }
    }
}

fn add_constant(image: &mut [f64], ch: usize, value: f64) {
    for v in &mut image[ch * HEIGHT * WIDTH..(ch + 1) * HEIGHT * WIDTH] {
        *v += value;
    }
}

/// Table row / column of a point in the top-down exterior view.
fn exterior_row(p: &[f64; 3]) -> f64 {
    (p[0] - 0.1) / 0.8 * 11.0
}
fn exterior_col(p: &[f64; 3]) -> f64 {
    (p[1] + 0.5) / 1.0 * 19.0
}

impl Renderer {
    pub fn new(textures: Textures) -> Self {
        Self {
            textures,
            image: vec![0.0; IMAGE],
        }
    }

    /// Writes one frame `[2 views][15 patches][256 features]` into `out` (wrist first). With
    /// `noise`, adds N(0, 0.05²) to every element (drawn per view in patch order).
    pub fn render(&mut self, scene: &Scene, noise: Option<&mut Rng>, out: &mut [f32]) {
        assert_eq!(out.len(), FRAME_LATENTS, "frame buffer");
        let (ee, obj, g) = (scene.ee_m, scene.object_m, scene.gripper);
        // wrist_left: the object relative to the hand.
        let d = [obj[0] - ee[0], obj[1] - ee[1], obj[2] - ee[2]];
        self.load(0);
        blob(
            &mut self.image,
            0,
            6.0 + d[0] / 0.02,
            10.0 + d[1] / 0.02,
            1.5,
            2.5,
        );
        add_constant(&mut self.image, 1, 8.0 * d[2]);
        blob(&mut self.image, 2, 6.0, 10.0, 0.8, 1.0 + g);
        let (wrist, exterior) = out.split_at_mut(VIEW_LATENTS);
        patchify(&self.image, wrist);
        // exterior_1_left: the table from above.
        self.load(1);
        blob(
            &mut self.image,
            0,
            exterior_row(&ee),
            exterior_col(&ee),
            1.2,
            2.0,
        );
        blob(
            &mut self.image,
            1,
            exterior_row(&obj),
            exterior_col(&obj),
            1.2,
            2.0,
        );
        add_constant(&mut self.image, 2, 5.0 * (ee[2] - 0.4));
        add_constant(&mut self.image, 3, 2.0 * g);
        patchify(&self.image, exterior);
        if let Some(rng) = noise {
            for v in out.iter_mut() {
                *v = (*v as f64 + NOISE_STD * rng.normal()) as f32;
            }
        }
    }

    fn load(&mut self, view: usize) {
        let t = if view == 0 {
            &self.textures.wrist
        } else {
            &self.textures.exterior
        };
        for (dst, src) in self.image.iter_mut().zip(t) {
            *dst = *src as f64;
        }
    }
}

/// Patch p = r·5 + c, feature = ch·16 + dy·4 + dx, value = z[ch, 4r + dy, 4c + dx].
fn patchify(image: &[f64], out: &mut [f32]) {
    let cols = WIDTH / PATCH;
    for r in 0..HEIGHT / PATCH {
        for c in 0..cols {
            let p = r * cols + c;
            for ch in 0..CHANNELS {
                for dy in 0..PATCH {
                    for dx in 0..PATCH {
                        let f = ch * PATCH * PATCH + dy * PATCH + dx;
                        let z = image[(ch * HEIGHT + PATCH * r + dy) * WIDTH + PATCH * c + dx];
                        out[p * FEATURES + f] = z as f32;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::kinematics::{ee_position, HOME_Q_RAD};
    use super::*;

    fn texture_path() -> std::path::PathBuf {
        std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("../../shared/reach-world/texture.safetensors")
    }

    fn worked_frame(textures: Textures) -> Vec<f32> {
        let ee = ee_position(&HOME_Q_RAD);
        let scene = Scene {
            ee_m: ee,
            object_m: [ee[0] + 0.1, ee[1] - 0.1, ee[2]],
            gripper: 0.0,
        };
        let mut out = vec![0.0; FRAME_LATENTS];
        Renderer::new(textures).render(&scene, None, &mut out);
        out
    }

    #[test]
    fn the_worked_values_of_the_readme() {
        let out = worked_frame(Textures::load(&texture_path()).unwrap());
        let (wrist, exterior) = out.split_at(VIEW_LATENTS);
        let sum = |v: &[f32]| v.iter().map(|x| *x as f64).sum::<f64>();
        assert!(
            (sum(exterior) - -160.85763).abs() < 1e-3,
            "{}",
            sum(exterior)
        );
        assert!((sum(wrist) - 50.98986).abs() < 1e-3, "{}", sum(wrist));
        assert!((exterior[12 * FEATURES + 17] - 1.2875459).abs() < 1e-5);
        assert!((wrist[7 * FEATURES] - 0.3739428).abs() < 1e-5);
    }

    #[test]
    fn patch_layout_puts_each_pixel_where_the_readme_says() {
        // Wrist blob centre (6, 10) + d/0.02 with d = (0.1, −0.1, 0): pixel (11, 5) → patch r 2,
        // c 1 (p 11), dy 3, dx 1, channel 0 → feature 13 carries the peak 2.5.
        let out = worked_frame(Textures::zeros());
        assert!((out[11 * FEATURES + 13] - 2.5).abs() < 1e-6);
        let max = out[..VIEW_LATENTS]
            .iter()
            .enumerate()
            .filter(|(f, _)| (f % FEATURES) < 16)
            .map(|(_, v)| *v)
            .fold(f32::MIN, f32::max);
        assert_eq!(max, out[11 * FEATURES + 13]);
    }

    #[test]
    fn noise_has_the_specified_spread() {
        let scene = Scene {
            ee_m: [0.5, 0.0, 0.3],
            object_m: [0.5, 0.0, 0.3],
            gripper: 0.0,
        };
        let mut r = Renderer::new(Textures::zeros());
        let (mut clean, mut noisy) = (vec![0.0; FRAME_LATENTS], vec![0.0; FRAME_LATENTS]);
        r.render(&scene, None, &mut clean);
        r.render(&scene, Some(&mut Rng::new(3)), &mut noisy);
        let n = FRAME_LATENTS as f64;
        let var = clean
            .iter()
            .zip(&noisy)
            .map(|(a, b)| ((b - a) as f64).powi(2))
            .sum::<f64>()
            / n;
        assert!((var.sqrt() - NOISE_STD).abs() < 0.003, "{}", var.sqrt());
    }
}
