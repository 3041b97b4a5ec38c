//! The reasoning network Ω (paper §IV-A, DESIGN.md §8): from the K action-object images and
//! action symbols of a skeleton to the controller parameters ĉ_{1:K}, the exponentiated cost
//! prediction z ∈ [0, 1] and the cost biases v̄_{1:K}.
//!
//! Each image goes through the same CNN; its features and the action's one-hot are the input
//! at step k of a bidirectional GRU, so every ĉ_k sees the whole sequence. Skeletons of
//! different K share a batch: the GRU runs once per K on the examples of that length (no
//! padding, which the backward direction would read), and the outputs are put back in the
//! batch's order. The `no_recurrent` variant replaces the GRU by a per-step layer of the same
//! output width, so each step sees only its own image and symbol.

use crate::init;
use tch::nn::{self, RNN};
use tch::{Kind, Tensor};

/// Sizes of Ω (DESIGN.md §8's defaults).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReasonConfig {
    /// Channels of an action-object image (depth + n_O masks).
    pub channels: i64,
    /// Action symbols (the one-hot's width).
    pub symbols: i64,
    /// CNN output features.
    pub features: i64,
    /// GRU width per direction.
    pub hidden: i64,
    /// ĉ_k's size n_c.
    pub n_c: i64,
    /// Whether the steps are joined by the bidirectional GRU (false: `no_recurrent`).
    pub recurrent: bool,
    /// Two channels of pixel coordinates (x and y in [−1, 1]) beside each image, so that the
    /// convolutions see where they are ("CoordConv"): the controller's target is a position
    /// read off the image.
    pub coords: bool,
    /// Spatial soft-argmax keypoints beside the CNN's features: the expected (x, y) pixel
    /// position, in [−1, 1], of each channel of the second convolution's map (a softmax over
    /// its positions), so that where things are in the image reaches the controller as
    /// coordinates rather than through the last linear layer's reading of a 4 × 4 map.
    pub keypoints: bool,
    /// The masks' moments beside the CNN's features ([`mask_moments`]): each mask channel's
    /// presence, centroid, spreads and correlation in the image, computed at full
    /// resolution (a fixed layer, no parameters), and a learnt tanh layer of
    /// [`MOMENT_FEATURES`] on them, so that where the masked objects lie reaches the
    /// controller's target to a fraction of a pixel: a 64 × 64 image of the table has
    /// pixels of about 3.5 cm, and a grasp closes within 3 cm of the stick's axis.
    pub moments: bool,
    /// ĉ_k gains a linear term in the GRU's input at step k (the CNN's features of image k,
    /// with their keypoints, and the action's one-hot), beside the GRU's state: a path from
    /// the image to c, and so to an anchored ψ's target φ*(c), that does not pass through the
    /// recurrence's saturating gates.
    pub skip: bool,
    /// A linear head from each image's step input (the CNN's features, with their keypoints,
    /// and the action's one-hot) to the scene's geometry (where the goal, the stick and its
    /// ends lie on the table, `dataset::SCENE_GEOMETRY`), trained by an auxiliary loss
    /// ([`crate::model::LossConfig::w_scene`]): a label for what the CNN must see, beside
    /// the targets φ* that only a few rest rows per trajectory supervise.
    pub geometry: bool,
    /// Each skeleton's scene points for an anchored ψ's target (`crate::energy::EnergyConfig::points`):
    /// per geometry entry the mean of the geometry head's readings over the skeleton's images
    /// whose masks show it (`dataset::geometry_mask`), detached, so that only the scene loss
    /// trains the head. Needs `geometry`.
    pub points: bool,
    /// The geometry head reads the masks' moments alone, with their pairwise products
    /// ([`quadratic`]), one linear head per action symbol, rather than the step's input: a quadratic in the moments, fitted
    /// by least squares, places the stick and its ends to a fraction of a pixel, while the
    /// CNN's features let the head fit the training scenes. Needs `moments` and `geometry`.
    pub scene_moments: bool,
    /// Whether a grasp's image shows end 1 (`dataset::image_objects`), for which entries of
    /// the geometry an image shows.
    pub grasp_end1: bool,
}

impl Default for ReasonConfig {
    fn default() -> Self {
        Self {
            channels: 3,
            symbols: schemas::skeletons::ActionId::COUNT as i64,
            features: 128,
            hidden: 256,
            n_c: 64,
            recurrent: true,
            coords: false,
            keypoints: false,
            moments: false,
            skip: false,
            geometry: false,
            points: false,
            scene_moments: false,
            grasp_end1: true,
        }
    }
}

/// The entries of `dataset::SCENE_GEOMETRY` that are the scene's points, as (x, y) pairs in
/// `crate::energy::SCENE_POINTS`' order: the goal, the stick's centre, end 1, end 2.
const POINT_ENTRIES: [i64; 8] = [0, 1, 2, 3, 6, 7, 8, 9];

/// Ω's outputs for a batch of B skeletons with ΣK actions.
#[derive(Debug)]
pub struct Reasoned {
    /// ΣK × n_c, example after example.
    pub c_hat: Tensor,
    /// ΣK.
    pub v_bar: Tensor,
    /// B, in [0, 1].
    pub z: Tensor,
    /// ΣK × `dataset::SCENE_GEOMETRY`: the scene's geometry read off each image
    /// ([`ReasonConfig::geometry`]).
    pub geometry: Option<Tensor>,
    /// ΣK × 8: per image its skeleton's goal, stick centre, end 1 and end 2 (x, y) from the
    /// geometry head ([`ReasonConfig::points`]), the same for every image of a skeleton; 0
    /// where none of its images shows the object.
    pub points: Option<Tensor>,
}

#[derive(Debug)]
pub struct Reason {
    /// The first two convolutions (the keypoints' map).
    trunk: nn::Sequential,
    /// The last two convolutions and the linear layer to `features`.
    cnn: nn::Sequential,
    sequence: Sequence,
    /// The tanh layer on the masks' moments ([`ReasonConfig::moments`]).
    moments: Option<nn::Linear>,
    c_head: nn::Linear,
    /// ĉ's linear term in the step's input ([`ReasonConfig::skip`]).
    skip_head: Option<nn::Linear>,
    /// The scene's geometry from the step's input ([`ReasonConfig::geometry`]).
    geometry_head: Option<nn::Linear>,
    v_head: nn::Linear,
    z_head: nn::Linear,
    cfg: ReasonConfig,
}

/// The normal equations of the moments' scene head per action symbol (AᵀA, AᵀY and the
/// images counted), accumulated by [`Reason::accumulate_scene_fit`].
#[derive(Debug, Default)]
pub struct SceneFit {
    pub per_symbol: std::collections::BTreeMap<i64, (Tensor, Tensor, usize)>,
}

#[derive(Debug)]
enum Sequence {
    Gru(nn::GRU),
    /// `no_recurrent`: a per-step layer with the bidirectional GRU's output width.
    PerStep(nn::Linear),
}

impl Reason {
    /// The CNN: four convolutions (16, 32, 64 channels of 5 × 5, then 64 of 3 × 3, stride 2,
    /// padding that halves the size), ReLU, then a linear layer to `features`; for 64 × 64
    /// images the last map is 64 × 4 × 4. Its parameters keep the names of one PyTorch
    /// `nn.Sequential` (`cnn.0`, `cnn.2`, …, `cnn.9`), split after the second convolution.
    pub fn new(p: &nn::Path, cfg: ReasonConfig, image_size: i64) -> Self {
        let mut side = image_size;
        let mut trunk = nn::seq();
        let mut cnn = nn::seq();
        let mut ch = cfg.channels + if cfg.coords { 2 } else { 0 };
        for (i, (out, k)) in [(16, 5), (32, 5), (64, 5), (64, 3)].into_iter().enumerate() {
            let part = if i < 2 { &mut trunk } else { &mut cnn };
            *part = std::mem::replace(part, nn::seq())
                .add(nn::conv2d(
                    p / "cnn" / (2 * i),
                    ch,
                    out,
                    k,
                    init::conv(ch, k, 2, k / 2),
                ))
                .add_fn(|x| x.relu());
            ch = out;
            side = (side + 2 * (k / 2) - k) / 2 + 1;
        }
        let flat = ch * side * side;
        let cnn = cnn
            .add_fn(|x| x.flatten(1, -1))
            .add(nn::linear(
                p / "cnn" / 9,
                flat,
                cfg.features,
                init::linear(flat),
            ))
            .add_fn(|x| x.relu());
        let n_moments = MOMENTS_PER_MASK * (cfg.channels - 1);
        let input = cfg.features
            + cfg.symbols
            + if cfg.keypoints { 2 * KEYPOINT_MAPS } else { 0 }
            + if cfg.moments {
                n_moments + MOMENT_FEATURES
            } else {
                0
            };
        let sequence = if cfg.recurrent {
            Sequence::Gru(nn::gru(
                p / "gru",
                input,
                cfg.hidden,
                init::gru(cfg.hidden, true),
            ))
        } else {
            Sequence::PerStep(nn::linear(
                p / "step",
                input,
                2 * cfg.hidden,
                init::linear(input),
            ))
        };
        let out = 2 * cfg.hidden;
        Self {
            trunk,
            cnn,
            sequence,
            moments: cfg.moments.then(|| {
                nn::linear(
                    p / "moments",
                    n_moments,
                    MOMENT_FEATURES,
                    init::linear(n_moments),
                )
            }),
            c_head: nn::linear(p / "c_head", out, cfg.n_c, init::linear(out)),
            skip_head: cfg
                .skip
                .then(|| nn::linear(p / "skip_head", input, cfg.n_c, init::linear(input))),
            geometry_head: cfg.geometry.then(|| {
                // From the moments, one head per action symbol: what a mask channel holds
                // depends on the action (the stick for a grasp, end 1 for touchStick(end 1)).
                let (input, heads) = if cfg.scene_moments {
                    (n_moments + n_moments * (n_moments + 1) / 2, cfg.symbols)
                } else {
                    (input, 1)
                };
                nn::linear(
                    p / "geometry_head",
                    input,
                    heads * dataset::SCENE_GEOMETRY as i64,
                    init::linear(input),
                )
            }),
            v_head: nn::linear(p / "v_head", out, 1, init::linear(out)),
            z_head: nn::linear(p / "z_head", out, 1, init::linear(out)),
            cfg,
        }
    }

    /// Ω on a batch: `images` ΣK × channels × H × W, `action_ids` ΣK (i64), `lengths` the K
    /// of each example.
    pub fn forward(&self, images: &Tensor, action_ids: &Tensor, lengths: &[i64]) -> Reasoned {
        let map = if self.cfg.coords {
            with_coords(images).apply(&self.trunk)
        } else {
            images.apply(&self.trunk)
        };
        let feats = map.apply(&self.cnn);
        let feats = if self.cfg.keypoints {
            Tensor::cat(&[feats, soft_argmax(&map)], 1)
        } else {
            feats
        };
        let mut moments = None;
        let feats = match &self.moments {
            Some(l) => {
                let m = mask_moments(&images.narrow(1, 1, self.cfg.channels - 1));
                let hidden = m.apply(l).tanh();
                let feats = Tensor::cat(&[feats, m.shallow_clone(), hidden], 1);
                moments = Some(m);
                feats
            }
            None => feats,
        };
        let onehot = action_ids.one_hot(self.cfg.symbols).to_kind(feats.kind());
        let x = Tensor::cat(&[feats, onehot], 1);
        let states = match &self.sequence {
            Sequence::PerStep(l) => x.apply(l).tanh(),
            Sequence::Gru(gru) => by_length(&x, lengths, |xs| gru.seq(xs).0),
        };
        // z from the mean state of each example's steps.
        let device = x.device();
        let example_of: Vec<i64> = lengths
            .iter()
            .enumerate()
            .flat_map(|(e, &k)| std::iter::repeat_n(e as i64, k as usize))
            .collect();
        let index = Tensor::from_slice(&example_of).to_device(device);
        let b = lengths.len() as i64;
        let sums = Tensor::zeros([b, states.size()[1]], (states.kind(), device))
            .index_add(0, &index, &states);
        let k = Tensor::from_slice(lengths)
            .to_device(device)
            .to_kind(states.kind())
            .unsqueeze(1);
        let z = (sums / k).apply(&self.z_head).sigmoid().squeeze_dim(1);
        let geometry = self.geometry_head.as_ref().map(|l| match &moments {
            Some(m) if self.cfg.scene_moments => {
                let g = dataset::SCENE_GEOMETRY as i64;
                let all = Tensor::cat(&[m.shallow_clone(), quadratic(m)], 1)
                    .apply(l)
                    .reshape([-1, self.cfg.symbols, g]);
                let at = action_ids.reshape([-1, 1, 1]).expand([-1, 1, g], false);
                all.gather(1, &at, false).squeeze_dim(1)
            }
            _ => x.apply(l),
        });
        let points = match (&geometry, self.cfg.points) {
            (Some(g), true) => {
                let shown = self.shown(action_ids, g.kind());
                let sum = |v: &Tensor| {
                    Tensor::zeros([b, v.size()[1]], (v.kind(), device)).index_add(0, &index, v)
                };
                let mean = sum(&(g.detach() * &shown)) / sum(&shown).clamp_min(1.0);
                let at = Tensor::from_slice(&POINT_ENTRIES).to_device(device);
                Some(mean.index_select(1, &at).index_select(0, &index))
            }
            _ => None,
        };
        let c_hat = match &self.skip_head {
            Some(l) => states.apply(&self.c_head) + x.apply(l),
            None => states.apply(&self.c_head),
        };
        Reasoned {
            c_hat,
            v_bar: states.apply(&self.v_head).squeeze_dim(1),
            z,
            geometry,
            points,
        }
    }

    /// The moments' scene head's design matrix for `images` (N × F, f64): a column of ones
    /// (the bias), the masks' moments and their pairwise products, as `forward` reads them.
    /// `None` unless the head reads the moments.
    fn scene_design(&self, images: &Tensor) -> Option<Tensor> {
        if !(self.cfg.scene_moments && self.geometry_head.is_some()) {
            return None;
        }
        let m = mask_moments(&images.narrow(1, 1, self.cfg.channels - 1)).to_kind(Kind::Double);
        let ones = Tensor::ones([m.size()[0], 1], (Kind::Double, m.device()));
        Some(Tensor::cat(&[ones, m.shallow_clone(), quadratic(&m)], 1))
    }

    /// Adds `images`' rows to the normal equations of the moments' scene head: per action
    /// symbol AᵀA and AᵀY, Y each image's geometry (`want`, ΣK × `dataset::SCENE_GEOMETRY`).
    /// Does nothing unless the head reads the moments.
    pub fn accumulate_scene_fit(
        &self,
        fit: &mut SceneFit,
        images: &Tensor,
        action_ids: &Tensor,
        want: &Tensor,
    ) {
        let Some(a) = self.scene_design(images) else {
            return;
        };
        let y = want.to_kind(Kind::Double);
        let ids = Vec::<i64>::try_from(action_ids.to_device(tch::Device::Cpu))
            .expect("action ids are a 1-D i64 tensor");
        for s in 0..self.cfg.symbols {
            let rows: Vec<i64> = (0..ids.len() as i64)
                .filter(|&r| ids[r as usize] == s)
                .collect();
            if rows.is_empty() {
                continue;
            }
            let at = Tensor::from_slice(&rows).to_device(a.device());
            let (a_s, y_s) = (a.index_select(0, &at), y.index_select(0, &at));
            let entry = fit.per_symbol.entry(s).or_insert_with(|| {
                let f = a.size()[1];
                let g = y.size()[1];
                let opts = (Kind::Double, a.device());
                (Tensor::zeros([f, f], opts), Tensor::zeros([f, g], opts), 0)
            });
            entry.0 += a_s.tr().matmul(&a_s);
            entry.1 += a_s.tr().matmul(&y_s);
            entry.2 += rows.len();
        }
    }

    /// Sets the moments' scene head of every symbol that `fit` saw to its least-squares
    /// solution, (AᵀA + λI)⁻¹AᵀY with λ = 10⁻⁶·tr(AᵀA)/F against the exactly collinear
    /// columns (presence² is presence); the others keep their weights. Returns the symbols
    /// fitted.
    pub fn set_scene_head(&self, fit: &SceneFit) -> usize {
        let Some(head) = &self.geometry_head else {
            return 0;
        };
        let g = dataset::SCENE_GEOMETRY as i64;
        tch::no_grad(|| {
            for (&s, (ata, aty, _)) in &fit.per_symbol {
                let f = ata.size()[0];
                let ridge = ata.trace().double_value(&[]) / f as f64 * 1e-6;
                let eye = Tensor::eye(f, (Kind::Double, ata.device())) * ridge;
                let w = Tensor::linalg_solve(&(ata + eye), aty, true); // F × G
                let kind = head.ws.kind();
                head.bs
                    .as_ref()
                    .expect("the scene head has a bias")
                    .narrow(0, s * g, g)
                    .copy_(&w.get(0).to_kind(kind));
                head.ws
                    .narrow(0, s * g, g)
                    .copy_(&w.narrow(0, 1, f - 1).tr().to_kind(kind));
            }
        });
        fit.per_symbol.len()
    }

    /// The scene head's parameters, for freezing them after [`Reason::set_scene_head`].
    pub fn scene_head_params(&self) -> Vec<Tensor> {
        crate::init::linear_params(self.geometry_head.as_ref())
    }

    /// Per image (ΣK × `dataset::SCENE_GEOMETRY`, 0/1): which geometry entries its masks show.
    fn shown(&self, action_ids: &Tensor, kind: tch::Kind) -> Tensor {
        use schemas::skeletons::ActionId;
        let table: Vec<f32> = ActionId::ALL
            .iter()
            .flat_map(|&a| dataset::geometry_mask(a, self.cfg.grasp_end1))
            .map(|m| if m { 1.0 } else { 0.0 })
            .collect();
        Tensor::from_slice(&table)
            .reshape([ActionId::COUNT as i64, dataset::SCENE_GEOMETRY as i64])
            .to_device(action_ids.device())
            .to_kind(kind)
            .index_select(0, action_ids)
    }
}

/// Runs `f` on the rows of `x` (ΣK × d, example after example, example e holding lengths[e]
/// rows) grouped by K as (B_K × K × d) sequences, and returns its (B_K × K × d') outputs as
/// ΣK × d' rows in `x`'s order. Shared by Ω's GRU and the adaptation network's.
pub(crate) fn by_length(x: &Tensor, lengths: &[i64], f: impl Fn(&Tensor) -> Tensor) -> Tensor {
    let device = x.device();
    let mut starts = Vec::with_capacity(lengths.len());
    let mut at = 0i64;
    for &k in lengths {
        starts.push(at);
        at += k;
    }
    let mut ks: Vec<i64> = lengths.to_vec();
    ks.sort_unstable();
    ks.dedup();
    let mut outputs = Vec::new();
    // Row order of the concatenated outputs, to invert at the end.
    let mut order: Vec<i64> = Vec::with_capacity(at as usize);
    for k in ks {
        let rows: Vec<i64> = lengths
            .iter()
            .zip(&starts)
            .filter(|(l, _)| **l == k)
            .flat_map(|(_, &s)| s..s + k)
            .collect();
        let n = rows.len() as i64 / k;
        let idx = Tensor::from_slice(&rows).to_device(device);
        let xs = x.index_select(0, &idx).reshape([n, k, -1]);
        let ys = f(&xs);
        let d = ys.size()[2];
        outputs.push(ys.reshape([n * k, d]));
        order.extend(rows);
    }
    let cat = Tensor::cat(&outputs, 0);
    // inverse[r] = position of row r in `order`.
    let mut inverse = vec![0i64; order.len()];
    for (pos, &r) in order.iter().enumerate() {
        inverse[r as usize] = pos as i64;
    }
    cat.index_select(0, &Tensor::from_slice(&inverse).to_device(device))
}

/// Channels of the second convolution's map, each one keypoint ([`ReasonConfig::keypoints`]).
pub const KEYPOINT_MAPS: i64 = 32;

/// The spatial soft-argmax of `maps` (N × C × H × W): per channel, the softmax over the H·W
/// positions and the expected column and row coordinate under it (−1 … 1, as in
/// [`with_coords`]); N × 2C, the C x-coordinates then the C y-coordinates.
fn soft_argmax(maps: &Tensor) -> Tensor {
    let (n, c, h, w) = maps.size4().expect("maps are N × C × H × W");
    let opts = (maps.kind(), maps.device());
    let p = maps.reshape([n, c, h * w]).softmax(-1, maps.kind());
    let (xs, ys) = flat_grid(h, w, opts);
    let grid = Tensor::stack(&[xs, ys], 1); // (H·W) × 2
    // (N × C × HW) · (HW × 2) → N × C × 2 → N × 2 × C → N × 2C.
    p.matmul(&grid).transpose(1, 2).reshape([n, 2 * c])
}

/// The column's and the row's coordinate of each of H·W positions in row-major order, each
/// from −1 to 1 (as in [`with_coords`]).
fn flat_grid(h: i64, w: i64, opts: (tch::Kind, tch::Device)) -> (Tensor, Tensor) {
    (
        Tensor::linspace(-1.0, 1.0, w, opts).repeat([h]),
        Tensor::linspace(-1.0, 1.0, h, opts).repeat_interleave_self_int(w, 0, None),
    )
}

/// The products x_i·x_j, i ≤ j, of each row of `x` (N × d → N × d(d + 1)/2), row-major
/// over the upper triangle.
fn quadratic(x: &Tensor) -> Tensor {
    let d = x.size()[1];
    let (i, j): (Vec<i64>, Vec<i64>) = (0..d).flat_map(|i| (i..d).map(move |j| (i, j))).unzip();
    let at = |v: Vec<i64>| x.index_select(1, &Tensor::from_slice(&v).to_device(x.device()));
    at(i) * at(j)
}

/// Numbers per mask channel in [`mask_moments`].
pub const MOMENTS_PER_MASK: i64 = 6;
/// Width of the learnt layer on the masks' moments ([`ReasonConfig::moments`]).
pub const MOMENT_FEATURES: i64 = 64;

/// Each channel of `masks` (N × C × H × W, values in [0, 1]) as six numbers, in the pixel
/// coordinates of [`with_coords`] (−1 … 1, pixel centres at the linspace's points): whether
/// the mask holds any pixel (1 or 0), its centroid (x̄, ȳ), its spreads σ_x, σ_y and their
/// correlation ρ. An empty mask gives six zeros. N × 6C, channel after channel. The masks are
/// data, so nothing here needs a gradient.
fn mask_moments(masks: &Tensor) -> Tensor {
    let (n, c, h, w) = masks.size4().expect("masks are N × C × H × W");
    let opts = (masks.kind(), masks.device());
    let m = masks.reshape([n, c, h * w]);
    let (xs, ys) = flat_grid(h, w, opts);
    let mass = m.sum_dim_intlist(&[-1i64][..], false, masks.kind());
    let present = mass.gt(0.5).to_kind(masks.kind());
    let denom = mass.clamp_min(1e-9);
    let mean = |v: &Tensor| (&m * v).sum_dim_intlist(&[-1i64][..], false, masks.kind()) / &denom;
    let (mx, my) = (mean(&xs), mean(&ys));
    let xy = mean(&(&xs * &ys)) - &mx * &my;
    let vx = (mean(&(&xs * &xs)) - &mx * &mx).clamp_min(0.0);
    let vy = (mean(&(&ys * &ys)) - &my * &my).clamp_min(0.0);
    let (sx, sy) = (vx.sqrt(), vy.sqrt());
    let rho = (&xy / (&sx * &sy).clamp_min(1e-9)).clamp(-1.0, 1.0);
    // N × C × 6 → N × 6C.
    Tensor::stack(&[present, mx, my, sx, sy, rho], 2).reshape([n, MOMENTS_PER_MASK * c])
}

/// `images` (N × C × H × W) with two more channels: the column's and the row's coordinate,
/// each from −1 to 1.
fn with_coords(images: &Tensor) -> Tensor {
    let (n, _, h, w) = images.size4().expect("images are N × C × H × W");
    let opts = (images.kind(), images.device());
    let xs = Tensor::linspace(-1.0, 1.0, w, opts)
        .view([1, 1, 1, w])
        .expand([n, 1, h, w], false);
    let ys = Tensor::linspace(-1.0, 1.0, h, opts)
        .view([1, 1, h, 1])
        .expand([n, 1, h, w], false);
    Tensor::cat(&[images, &xs, &ys], 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Claimed: a mask's moments are its presence, centroid, spreads and correlation in the
    /// −1 … 1 pixel coordinates, computed by hand for a two-pixel diagonal mask (x̄ and ȳ
    /// differ, so swapped axes fail; ρ = −1 for an anti-diagonal); an empty mask gives zeros;
    /// an Ω with `moments` runs on images of the design's size.
    #[test]
    fn a_masks_moments_are_its_centroid_and_spread() {
        let (h, w) = (3i64, 5i64);
        let masks = Tensor::zeros([1, 2, h, w], (tch::Kind::Double, tch::Device::Cpu));
        // Channel 0: pixels (row 0, column 4) and (row 2, column 2): x = 1 and 0, y = −1 and 1.
        let _ = masks.get(0).get(0).get(0).get(4).fill_(1.0);
        let _ = masks.get(0).get(0).get(2).get(2).fill_(1.0);
        let m = mask_moments(&masks);
        assert_eq!(m.size(), [1, 12]);
        let got: Vec<f64> = (0..12).map(|i| m.double_value(&[0, i])).collect();
        let want = [1.0, 0.5, 0.0, 0.5, 1.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        for (g, e) in got.iter().zip(want) {
            assert!((g - e).abs() < 1e-9, "{got:?} against {want:?}");
        }
        let vs = runs_on_design_images(ReasonConfig {
            coords: true,
            moments: true,
            ..ReasonConfig::default()
        });
        assert!(vs.variables().contains_key("moments.weight"));
    }

    /// Asserts that an Ω of `cfg` runs on three random images of the design's size (two
    /// skeletons, K = 1 and 2) and gives one ĉ of n_c per image; returns its parameters.
    fn runs_on_design_images(cfg: ReasonConfig) -> nn::VarStore {
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let omega = Reason::new(&vs.root(), cfg, 64);
        let images = Tensor::rand([3, 3, 64, 64], (tch::Kind::Float, tch::Device::Cpu));
        let out = omega.forward(&images, &Tensor::from_slice(&[0i64, 1, 2]), &[1, 2]);
        assert_eq!(out.c_hat.size(), [3, cfg.n_c]);
        vs
    }

    /// Claimed: with `scene_moments` the geometry head is a linear map of the masks' moments
    /// and their pairwise products ([`quadratic`]: x_i·x_j for i ≤ j, in that order), one map
    /// per action symbol: with each symbol's block of weights zero and its bias the symbol's
    /// number, every image reads its own action's number; with one weight on a product the
    /// reading moves by that product alone, whatever the CNN's features are.
    #[test]
    fn a_scene_head_on_the_moments_reads_its_actions_quadratic() {
        let x = Tensor::from_slice(&[2.0f64, 3.0, 5.0]).reshape([1, 3]);
        let q: Vec<f64> = Vec::try_from(quadratic(&x).flatten(0, -1)).unwrap();
        assert_eq!(q, [4.0, 6.0, 10.0, 9.0, 15.0, 25.0]);
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let cfg = ReasonConfig {
            moments: true,
            geometry: true,
            scene_moments: true,
            ..ReasonConfig::default()
        };
        let omega = Reason::new(&vs.root(), cfg, 64);
        let g = dataset::SCENE_GEOMETRY as i64;
        let n_m = MOMENTS_PER_MASK * (cfg.channels - 1);
        let vars = vs.variables();
        let (weight, bias) = (&vars["geometry_head.weight"], &vars["geometry_head.bias"]);
        assert_eq!(weight.size(), [cfg.symbols * g, n_m + n_m * (n_m + 1) / 2]);
        tch::no_grad(|| {
            let _ = weight.shallow_clone().zero_();
            let per_symbol: Vec<f32> = (0..cfg.symbols * g).map(|i| (i / g) as f32).collect();
            bias.shallow_clone().copy_(&Tensor::from_slice(&per_symbol));
            // Symbol 5's entry 3 reads the product of mask 0's centroid x (moment 1) with
            // itself: the quadratic's entry for (1, 1) comes after row 0's n_m products.
            let _ = weight.get(5 * g + 3).get(n_m + n_m).fill_(1.0);
        });
        let images = Tensor::zeros([3, 3, 64, 64], (tch::Kind::Float, tch::Device::Cpu));
        // Image 2's first mask is one pixel at column 48: centroid x = −1 + 2·48/63.
        let _ = images.get(2).get(1).get(10).get(48).fill_(1.0);
        let _ = images.get(0).get(0).fill_(0.7);
        let out = omega.forward(&images, &Tensor::from_slice(&[2i64, 0, 5]), &[1, 2]);
        let geo = out.geometry.expect("the head is on");
        let mx = -1.0 + 2.0 * 48.0 / 63.0;
        for (i, symbol) in [(0, 2.0), (1, 0.0), (2, 5.0)] {
            for e in 0..g {
                let want = symbol + if i == 2 && e == 3 { mx * mx } else { 0.0 };
                let got = geo.double_value(&[i, e]);
                assert!(
                    (got - want).abs() < 1e-5,
                    "image {i}, entry {e}: {got} against {want}"
                );
            }
        }
    }

    /// Claimed: the least-squares fit of the moments' scene head ([`Reason::set_scene_head`])
    /// reads back, per symbol, a geometry that is exactly a quadratic in the masks' moments —
    /// on the images fitted and on others — with a different quadratic per symbol; a symbol
    /// without images keeps its weights.
    #[test]
    fn a_fitted_scene_head_recovers_a_quadratic_geometry_per_symbol() {
        use world::rng::SplitMix64;
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let cfg = ReasonConfig {
            moments: true,
            geometry: true,
            scene_moments: true,
            ..ReasonConfig::default()
        };
        let omega = Reason::new(&vs.root(), cfg, 64);
        let g = dataset::SCENE_GEOMETRY as i64;
        let mut rng = SplitMix64::new(4);
        // Images with a random rectangle in each mask channel.
        let mut images = |n: i64| {
            let mut v = vec![0f32; (n * 3 * 64 * 64) as usize];
            for i in 0..n as usize {
                for ch in 1..3 {
                    let (x0, y0) = (
                        (rng.uniform() * 50.0) as usize,
                        (rng.uniform() * 50.0) as usize,
                    );
                    let (w, h) = (
                        2 + (rng.uniform() * 12.0) as usize,
                        2 + (rng.uniform() * 12.0) as usize,
                    );
                    for y in y0..y0 + h {
                        for x in x0..x0 + w {
                            v[((i * 3 + ch) * 64 + y) * 64 + x] = 1.0;
                        }
                    }
                }
            }
            Tensor::from_slice(&v).reshape([n, 3, 64, 64])
        };
        let (fitted, others) = (images(400), images(40));
        let symbols = |n: i64| {
            Tensor::from_slice(
                &(0..n)
                    .map(|i| [0i64, 3][(i % 2) as usize])
                    .collect::<Vec<_>>(),
            )
        };
        // Each symbol's geometry: its own random quadratic in the moments.
        let f = omega.scene_design(&fitted).unwrap().size()[1];
        let truth: Vec<Tensor> = (0..2)
            .map(|k| {
                let w: Vec<f64> = (0..f * g)
                    .map(|i| ((i * 7 + k * 13) as f64 * 0.37).sin())
                    .collect();
                Tensor::from_slice(&w).reshape([f, g])
            })
            .collect();
        let geometry = |imgs: &Tensor, ids: &Tensor| -> Tensor {
            let a = omega.scene_design(imgs).unwrap();
            let even = a.matmul(&truth[0]);
            let odd = a.matmul(&truth[1]);
            let is0 = ids.eq(0).unsqueeze(1).to_kind(Kind::Double);
            &even * &is0 + &odd * (1.0 - &is0)
        };
        let held = vs.variables()["geometry_head.weight"]
            .narrow(0, 5 * g, g)
            .copy();
        let mut fit = SceneFit::default();
        let ids = symbols(400);
        let want = geometry(&fitted, &ids);
        omega.accumulate_scene_fit(
            &mut fit,
            &fitted.narrow(0, 0, 250),
            &ids.narrow(0, 0, 250),
            &want.narrow(0, 0, 250),
        );
        omega.accumulate_scene_fit(
            &mut fit,
            &fitted.narrow(0, 250, 150),
            &ids.narrow(0, 250, 150),
            &want.narrow(0, 250, 150),
        );
        assert_eq!(omega.set_scene_head(&fit), 2);
        assert_eq!(fit.per_symbol[&3].2, 200);
        for (what, imgs, ids) in [
            ("fitted", &fitted, ids.shallow_clone()),
            ("other", &others, symbols(40)),
        ] {
            let want = geometry(imgs, &ids);
            let got = omega
                .forward(imgs, &ids, &[imgs.size()[0]])
                .geometry
                .unwrap()
                .to_kind(Kind::Double);
            let err = (&got - &want).abs().max().double_value(&[]);
            let scale = want.abs().max().double_value(&[]);
            assert!(
                err < 1e-3 * scale,
                "{what} images: the fitted head misses by {err:.3e} (geometry up to {scale:.2})"
            );
        }
        let after = vs.variables()["geometry_head.weight"]
            .narrow(0, 5 * g, g)
            .copy();
        assert_eq!(
            (after - held).abs().max().double_value(&[]),
            0.0,
            "symbol 5 had no images"
        );
    }

    /// Claimed: each channel's keypoint is the position of its peak (x along a row, y down a
    /// column, −1 … 1) when the map is sharp there, the centre when the map is flat, and an Ω
    /// with `keypoints` runs on images of the design's size.
    #[test]
    fn keypoints_are_where_the_maps_peak() {
        let (h, w) = (5i64, 4i64);
        let maps = Tensor::zeros([2, 3, h, w], (tch::Kind::Double, tch::Device::Cpu));
        // Channel 0 of image 0 peaks at row 1, column 3; channel 1 of image 1 at row 4,
        // column 0; every other channel is flat.
        let _ = maps.get(0).get(0).get(1).get(3).fill_(60.0);
        let _ = maps.get(1).get(1).get(4).get(0).fill_(60.0);
        let k = soft_argmax(&maps);
        assert_eq!(k.size(), [2, 6]);
        let at = |n: i64, i: i64| k.double_value(&[n, i]);
        let near = |a: f64, b: f64| (a - b).abs() < 1e-9;
        assert!(
            near(at(0, 0), 1.0) && near(at(0, 3), -1.0 + 2.0 / 4.0),
            "{k}"
        );
        assert!(near(at(1, 1), -1.0) && near(at(1, 4), 1.0), "{k}");
        for (n, i) in [(0, 1), (0, 2), (0, 4), (0, 5), (1, 0), (1, 3)] {
            assert!(
                near(at(n, i), 0.0),
                "a flat channel's keypoint is the centre: {k}"
            );
        }
        runs_on_design_images(ReasonConfig {
            coords: true,
            keypoints: true,
            ..ReasonConfig::default()
        });
    }

    /// Claimed: the coordinate channels follow the images' channels, x running −1 → 1 along
    /// each row and y along each column, the same for every image of the batch; and an Ω
    /// with `coords` takes images of the plain channel count.
    #[test]
    fn coordinate_channels_are_the_pixel_positions() {
        let images = Tensor::ones([2, 3, 4, 5], (tch::Kind::Float, tch::Device::Cpu));
        let x = with_coords(&images);
        assert_eq!(x.size(), [2, 5, 4, 5]);
        let at = |n: i64, c: i64, r: i64, col: i64| x.double_value(&[n, c, r, col]);
        assert_eq!(at(1, 2, 3, 4), 1.0, "an image channel is kept");
        for col in 0..5 {
            let want = -1.0 + 0.5 * col as f64;
            assert!((at(0, 3, 2, col) - want).abs() < 1e-6);
            assert!((at(1, 3, 0, col) - want).abs() < 1e-6);
        }
        for row in 0..4 {
            let want = -1.0 + 2.0 * row as f64 / 3.0;
            assert!((at(1, 4, row, 1) - want).abs() < 1e-6);
        }
        runs_on_design_images(ReasonConfig {
            coords: true,
            ..ReasonConfig::default()
        });
    }
}
