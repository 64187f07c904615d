//! The rustdct peers of the tile-processor benchmarks (`tileproc`, `tileproc_frame`): the same
//! stages with rustdct's 8-point transforms and scalar code elsewhere (the 2-D DCT-IV, the Bayer
//! MCLT, the pair correlation, and a whole tile: centres, four MCLTs, four pairs, peaks).

#![allow(clippy::needless_range_loop)] // pixel-grid loops over several arrays
#![allow(dead_code)] // each bench uses part of the peer

use std::sync::Arc;

use rustdct::{Dct2, Dct4, DctPlanner, Dst2};

use camd::tileproc::BayerPattern;
use camd::tileproc::correlation::{self, Prepared};
use camd::tileproc::geometry::{CameraPair, Mat3, PairDirection, Rig};
use camd::tileproc::image::{Frame, FrameKind};
use camd::tileproc::kernels::corr::{self, Corr15, PeakFit};
use camd::tileproc::kernels::mclt::{self, Tile16};
use camd::tileproc::kernels::types::{Block8, Clt, Spectrum};
use camd::tileproc::tasks::Task;

/// The rustdct peers.
pub struct Peer {
    dct4: Arc<dyn Dct4<f32>>,
    dct2: Arc<dyn Dct2<f32>>,
    dst2: Arc<dyn Dst2<f32>>,
    scratch: Vec<f32>,
}

impl Peer {
    pub fn new() -> Peer {
        let mut planner = DctPlanner::new();
        let dct4 = planner.plan_dct4(8);
        let dct2 = planner.plan_dct2(8);
        let dst2 = planner.plan_dst2(8);
        let len = dct4
            .get_scratch_len()
            .max(dct2.get_scratch_len())
            .max(dst2.get_scratch_len());
        Peer {
            dct4,
            dct2,
            dst2,
            scratch: vec![0.0; len],
        }
    }

    /// Orthonormal 2-D DCT-IV with rustdct: rows, transpose, rows, transpose.
    pub fn dct4_2d(&mut self, b: &mut Block8) {
        for row in b.0.iter_mut() {
            self.dct4.process_dct4_with_scratch(row, &mut self.scratch);
        }
        let mut t = b.transposed();
        for row in t.0.iter_mut() {
            self.dct4.process_dct4_with_scratch(row, &mut self.scratch);
        }
        *b = t.transposed();
        // rustdct's DCT-IV is unnormalised: √(2/8) per pass.
        for v in b.0.iter_mut().flatten() {
            *v *= 0.25;
        }
    }

    /// Bayer MCLT with rustdct transforms: per colour, window + cosine fold of the masked tile,
    /// one 2-D DCT-IV (two for green, as the symmetries allow), flips, phase rotation.
    pub fn mclt_bayer(&mut self, tile: &Tile16, pattern: BayerPattern, frac: [f32; 2]) -> [Clt; 3] {
        self.mclt_bayer_at(tile, pattern, [0, 0], frac)
    }

    /// [`Peer::mclt_bayer`] of a window whose top-left pixel has absolute parities
    /// `origin = [x0 & 1, y0 & 1]`.
    pub fn mclt_bayer_at(
        &mut self,
        tile: &Tile16,
        pattern: BayerPattern,
        origin: [usize; 2],
        frac: [f32; 2],
    ) -> [Clt; 3] {
        let pattern_at =
            |y: usize, x: usize| pattern.colour_of_parity(y + origin[1], x + origin[0]);
        let (wx, wy) = (mclt::sine_window(frac[0]), mclt::sine_window(frac[1]));
        let mut out = [Clt::default(); 3];
        for (colour, clt) in out.iter_mut().enumerate() {
            let mut masked = [[0.0f32; 16]; 16];
            for y in 0..16 {
                for x in 0..16 {
                    if pattern_at(y, x) == colour {
                        masked[y][x] = tile[y][x] * wx[x] * wy[y];
                    }
                }
            }
            let fold = |t: &[[f32; 16]; 16], h_sine: bool| {
                let mut rows = [[0.0f32; 16]; 8];
                for j in 0..4 {
                    for x in 0..16 {
                        rows[j][x] = -t[11 - j][x] - t[12 + j][x];
                        rows[4 + j][x] = t[j][x] - t[7 - j][x];
                    }
                }
                let mut b = Block8::ZERO;
                for (dst, src) in b.0.iter_mut().zip(&rows) {
                    *dst = mclt::fold16(src, h_sine);
                }
                b
            };
            let mut cc = fold(&masked, false);
            self.dct4_2d(&mut cc);
            let flip_h = |b: &Block8| {
                let mut o = *b;
                o.0.iter_mut().for_each(|r| r.reverse());
                o
            };
            let flip_v = |b: &Block8| {
                let mut o = *b;
                o.0.reverse();
                o
            };
            // Parity (py, px) of this colour's (first) lattice sets the signs of the flips.
            let (py, px) = (0..4)
                .map(|l| (l / 2, l % 2))
                .find(|&(y, x)| pattern_at(y, x) == colour)
                .unwrap_or((0, 0));
            let sgn = |p: usize| if p % 2 == 0 { 1.0f32 } else { -1.0 };
            let scale = |b: Block8, k: f32| {
                let mut o = b;
                o.0.iter_mut().flatten().for_each(|v| *v *= k);
                o
            };
            let (sc, cs, ss) = if colour == 1 {
                // Green: the horizontal-sine component needs its own transform (a DST-IV
                // horizontally = DCT-IV of the reversed fold with alternating output signs).
                let mut sc = fold(&masked, true);
                sc.0.iter_mut().for_each(|r| r.reverse());
                self.dct4_2d(&mut sc);
                sc.0.iter_mut()
                    .for_each(|r| r.iter_mut().skip(1).step_by(2).for_each(|v| *v = -*v));
                let k = sgn(px + py);
                let cs = scale(flip_v(&flip_h(&sc)), k);
                (sc, cs, scale(flip_v(&flip_h(&cc)), k))
            } else {
                (
                    scale(flip_h(&cc), sgn(px)),
                    scale(flip_v(&cc), sgn(py)),
                    scale(flip_v(&flip_h(&cc)), sgn(px + py)),
                )
            };
            *clt = Clt { cc, sc, cs, ss };
            mclt::rotate(clt, [-frac[0], -frac[1]]);
        }
        out
    }

    /// `Σ_c w_c·A_c·conj(B_c)` per quadrant, scalar.
    pub fn cross(&self, a: &[Clt; 3], b: &[Clt; 3], weights: [f32; 3]) -> Spectrum {
        let mut s = Spectrum::default();
        for c in 0..3 {
            let w = weights[c];
            for ky in 0..8 {
                for kx in 0..8 {
                    let (acc, asc, acs, ass) = (
                        a[c].cc.0[ky][kx],
                        a[c].sc.0[ky][kx],
                        a[c].cs.0[ky][kx],
                        a[c].ss.0[ky][kx],
                    );
                    let (bcc, bsc, bcs, bss) = (
                        b[c].cc.0[ky][kx],
                        b[c].sc.0[ky][kx],
                        b[c].cs.0[ky][kx],
                        b[c].ss.0[ky][kx],
                    );
                    let (a1r, a1i, a2r, a2i) = (acc - ass, -(asc + acs), acc + ass, acs - asc);
                    let (b1r, b1i, b2r, b2i) = (bcc - bss, -(bsc + bcs), bcc + bss, bcs - bsc);
                    s.q1re.0[ky][kx] += w * (a1r * b1r + a1i * b1i);
                    s.q1im.0[ky][kx] += w * (a1i * b1r - a1r * b1i);
                    s.q2re.0[ky][kx] += w * (a2r * b2r + a2i * b2i);
                    s.q2im.0[ky][kx] += w * (a2i * b2r - a2r * b2i);
                }
            }
        }
        s
    }

    /// The 15×15 pixel-domain tile of a normalised spectrum with rustdct for the inverse
    /// (DCT-II/DST-II give cos/sin at integers).
    pub fn tile(&mut self, s: &Spectrum) -> Corr15 {
        // Components, then vertical then horizontal inverse with rustdct.
        let mut comp = [[[0.0f32; 8]; 8]; 4]; // cc, sc, cs, ss as [ky][kx]
        for ky in 0..8 {
            for kx in 0..8 {
                let (r1, i1, r2, i2) = (
                    s.q1re.0[ky][kx],
                    s.q1im.0[ky][kx],
                    s.q2re.0[ky][kx],
                    s.q2im.0[ky][kx],
                );
                comp[0][ky][kx] = r1 + r2;
                comp[1][ky][kx] = -(i1 + i2);
                comp[2][ky][kx] = i2 - i1;
                comp[3][ky][kx] = r2 - r1;
            }
        }
        let mut hc = [[0.0f32; 8]; 15];
        let mut hs = [[0.0f32; 8]; 15];
        for kx in 0..8 {
            let mut col = |m: usize, sine: bool| {
                let mut v: Vec<f32> = (0..8).map(|ky| comp[m][ky][kx]).collect();
                if sine {
                    self.dst2
                        .process_dst2_with_scratch(&mut v, &mut self.scratch);
                } else {
                    self.dct2
                        .process_dct2_with_scratch(&mut v, &mut self.scratch);
                }
                v
            };
            let (vcc, vcs, vsc, vss) = (col(0, false), col(2, true), col(1, false), col(3, true));
            for y in 0..8 {
                let (scs, sss) = if y == 0 {
                    (0.0, 0.0)
                } else {
                    (vcs[y - 1], vss[y - 1])
                };
                hc[7 + y][kx] = vcc[y] + scs;
                hc[7 - y][kx] = vcc[y] - scs;
                hs[7 + y][kx] = vsc[y] + sss;
                hs[7 - y][kx] = vsc[y] - sss;
            }
        }
        let mut tile = [[0.0f32; 15]; 15];
        for row in 0..15 {
            let mut p = hc[row].to_vec();
            let mut q = hs[row].to_vec();
            self.dct2
                .process_dct2_with_scratch(&mut p, &mut self.scratch);
            self.dst2
                .process_dst2_with_scratch(&mut q, &mut self.scratch);
            for x in 0..8 {
                let qv = if x == 0 { 0.0 } else { q[x - 1] };
                tile[row][7 + x] = p[x] + qv;
                tile[row][7 - x] = p[x] - qv;
            }
        }
        tile
    }

    /// One tile-pair correlation (weights 1, fat zero 5, the given low-pass) → peak.
    pub fn correlate(&mut self, a: &[Clt; 3], b: &[Clt; 3], lowpass: &[f32; 8]) -> corr::Peak {
        let mut s = self.cross(a, b, [1.0; 3]);
        let fz = 5.0 * corr::mean_amplitude(&s);
        corr::normalise(&mut s, fz, lowpass);
        corr::find_peak(&self.tile(&s), 4, 2, PeakFit::Quadratic)
    }

    /// One task of a Bayer quad through the peer stages, like the software backend: tile
    /// centres, per camera the lattices' window-weighted means removed and the MCLT, per pair
    /// the weighted cross spectrum and phase normalisation, horizontal and (transposed) vertical
    /// sums, their tiles and the combined one, debiased peaks. Returns (residual, strength,
    /// residual_h, residual_v), or None behind a camera.
    pub fn process(
        &mut self,
        rig: &Rig,
        rotations: &[Mat3],
        prepared: &Prepared,
        frames: &[Frame],
        task: &Task,
    ) -> Option<[f32; 4]> {
        let [cx, cy] = task.reference_centre();
        let centres = rig.tile_centres_with(rotations, cx, cy, task.disparity as f64)?;
        let mut clts = Vec::with_capacity(frames.len());
        for (frame, tc) in frames.iter().zip(&centres) {
            let FrameKind::Bayer(pattern) = frame.kind else {
                panic!("the frame peer handles Bayer frames");
            };
            let fx = tc.centre[0] - 7.5;
            let fy = tc.centre[1] - 7.5;
            let (ix, iy) = (fx.round(), fy.round());
            let frac = [(fx - ix) as f32, (fy - iy) as f32];
            let (x0, y0) = (ix as i64 - frame.origin[0], iy as i64 - frame.origin[1]);
            let lat = frame.lattices(x0, y0);
            let (wx, wy) = (mclt::sine_window(frac[0]), mclt::sine_window(frac[1]));
            let mut tile = [[0.0f32; 16]; 16];
            for (l, block) in lat.iter().enumerate() {
                let (py, px) = (l / 2, l % 2);
                let (mut sw, mut sv) = (0.0f32, 0.0f32);
                for r in 0..8 {
                    for c in 0..8 {
                        let w = wy[py + 2 * r] * wx[px + 2 * c];
                        sw += w;
                        sv += w * block.0[r][c];
                    }
                }
                for r in 0..8 {
                    for c in 0..8 {
                        tile[py + 2 * r][px + 2 * c] = block.0[r][c] - sv / sw;
                    }
                }
            }
            let origin = [x0.rem_euclid(2) as usize, y0.rem_euclid(2) as usize];
            clts.push(self.mclt_bayer_at(&tile, pattern, origin, frac));
        }
        let cfg = &prepared.config;
        let (mut h, mut v) = (Spectrum::default(), Spectrum::default());
        let (mut nh, mut nv, mut scale_h, mut scale_v, mut unit_h, mut unit_v) =
            (0, 0, 0.0f32, 0.0f32, 0.0f32, 0.0f32);
        for pair in &rig.pairs {
            let CameraPair { a, b, direction } = *pair;
            let mut s = self.cross(&clts[a], &clts[b], cfg.colour_weights);
            let mean = corr::mean_amplitude(&s);
            let coherent = corr::normalise(&mut s, cfg.fat_zero * mean + 1e-20, &prepared.lowpass);
            let unit = coherent.max(1e-20) / (mean / (mean + cfg.noise_floor)).max(1e-6);
            let scale = correlation::pair_scale(pair, &centres);
            let (sum, n, sc, un) = match direction {
                PairDirection::Horizontal => (&mut h, &mut nh, &mut scale_h, &mut unit_h),
                PairDirection::Vertical => (&mut v, &mut nv, &mut scale_v, &mut unit_v),
                PairDirection::Diagonal => continue,
            };
            for (x, y) in [
                (&mut sum.q1re, &s.q1re),
                (&mut sum.q1im, &s.q1im),
                (&mut sum.q2re, &s.q2re),
                (&mut sum.q2im, &s.q2im),
            ] {
                for (p, q) in x.0.iter_mut().flatten().zip(y.0.iter().flatten()) {
                    *p += q;
                }
            }
            *n += 1;
            *sc += scale;
            *un += unit;
        }
        let peak = |t: &Corr15| {
            corr::find_peak_weighted(
                t,
                &prepared.debias,
                cfg.search_x,
                cfg.search_y,
                cfg.peak_fit,
            )
        };
        let tile_h = self.tile(&h);
        let tile_v = self.tile(&corr::transposed(&v));
        let mut combined = tile_h;
        for (c, t) in combined.iter_mut().zip(tile_v.iter()) {
            for (x, y) in c.iter_mut().zip(t.iter()) {
                *x += y;
            }
        }
        let (ph, pv, pc) = (peak(&tile_h), peak(&tile_v), peak(&combined));
        let (rh, rv) = (ph.x / (scale_h / nh as f32), pv.x / (scale_v / nv as f32));
        let mut strength = pc.strength / (unit_h + unit_v);
        let d = rh - rv;
        strength *= (-0.5 * d * d).exp();
        let residual = pc.x / ((scale_h + scale_v) / (nh + nv) as f32);
        Some([residual, strength, rh, rv])
    }
}
