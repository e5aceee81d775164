//! Pictures of perturbations: the paper's Fig. 6 (unperturbed / perturbation / perturbed for
//! several ε, the perturbation amplified with its scale printed) and an animated GIF of a
//! victim playing clean and attacked side by side, with the perturbation and centre hits.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use base64::Engine;
use plotters::prelude::*;

use seqattack_core::env::emulator::{SCREEN_H, SCREEN_W};
use seqattack_core::env::{AtariEnv, OBS_LEN};
use seqattack_core::reward::centre_reward;
use seqattack_eval::agent::{AgentSpec, AttackSpec, GreedyAgent, Policy};
use seqattack_eval::game::Game;
use seqattack_nets::atn::AtnPreset;

/// Side of a preprocessed frame.
const SIDE: usize = 84;
/// Fig. 6 panels are drawn this many times larger.
const ZOOM: usize = 3;

/// One row of Fig. 6: the newest frame of the observation and δ on it.
pub struct PerturbationRow {
    pub epsilon: f64,
    /// [84 × 84] in [0, 1].
    pub clean: Vec<f32>,
    /// [84 × 84], perturbed − clean.
    pub delta: Vec<f32>,
}

impl PerturbationRow {
    /// The amplification that maps max |δ| to half the grey range (δ shown as 0.5 + A·δ).
    pub fn amplification(&self) -> f64 {
        let m = self.delta.iter().fold(0f32, |m, d| m.max(d.abs())) as f64;
        if m > 0.0 { 0.5 / m } else { 1.0 }
    }
    fn perturbed(&self) -> Vec<f32> {
        self.clean
            .iter()
            .zip(&self.delta)
            .map(|(c, d)| (c + d).clamp(0.0, 1.0))
            .collect()
    }
    fn shown_delta(&self) -> Vec<f32> {
        let a = self.amplification() as f32;
        self.delta
            .iter()
            .map(|d| (0.5 + a * d).clamp(0.0, 1.0))
            .collect()
    }
    fn l2(&self) -> f64 {
        self.delta
            .iter()
            .map(|d| (*d as f64).powi(2))
            .sum::<f64>()
            .sqrt()
    }
}

/// An ATN at one budget, for Fig. 6.
#[derive(Clone, Debug, PartialEq)]
pub struct AtnAt {
    pub epsilon: f64,
    pub weights: PathBuf,
    pub preset: AtnPreset,
}

impl AtnAt {
    /// This ATN as an attack (its director, if any, the one recorded with it).
    pub fn attack(&self) -> Result<AttackSpec> {
        Ok(AttackSpec::Atn {
            weights: self.weights.clone(),
            preset: self.preset,
            director: None,
            budget: seqattack_attack::Budget::new(self.epsilon)?,
        })
    }
}

/// Pong for `victim`, with the preprocessing it was trained with.
/// The victim's game with its own wrappers and `sticky_actions` (the game drawn, not the
/// victim's training setting).
fn pong(seed: u64, victim: &Path, sticky_actions: f32) -> Result<AtariEnv> {
    let cfg = seqattack_core::env::AtariConfig {
        sticky_actions,
        ..seqattack_eval::agent::trained_env(victim)?
    };
    let rewards = seqattack_core::reward::tallied(cfg.game);
    Ok(AtariEnv::real(cfg, seed, rewards)?)
}

/// Play the clean victim `steps` agent steps from `seed`, then compute each ATN's δ on that
/// observation.
pub fn perturbation_rows(
    victim: &Path,
    atns: &[AtnAt],
    seed: u64,
    steps: u64,
) -> Result<Vec<PerturbationRow>> {
    let mut game = Game::start(pong(seed, victim, 0.0)?);
    let clean_spec = AgentSpec::clean(victim);
    let mut clean_agent = clean_spec.build()?;
    for _ in 0..steps {
        game.turn(&mut clean_agent, |_, _| Ok(()))?;
    }
    let obs = game.observation().to_vec();
    let clean: Vec<f32> = obs[3 * OBS_LEN..]
        .iter()
        .map(|&b| b as f32 / 255.0)
        .collect();
    let mut rows = Vec::new();
    for atn in atns {
        let mut g = clean_spec.attacked(atn.attack()?).build()?;
        g.keep_delta = true;
        g.act(&obs);
        rows.push(PerturbationRow {
            epsilon: atn.epsilon,
            clean: clean.clone(),
            delta: g
                .last_delta_newest()
                .context("the ATN gave no perturbation")?,
        });
    }
    Ok(rows)
}

fn grey_png(values: &[f32], w: usize, h: usize, zoom: usize) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, (w * zoom) as u32, (h * zoom) as u32);
        enc.set_color(png::ColorType::Grayscale);
        let mut wr = enc.write_header()?;
        let mut data = Vec::with_capacity(w * h * zoom * zoom);
        for y in 0..h * zoom {
            for x in 0..w * zoom {
                data.push((values[(y / zoom) * w + x / zoom] * 255.0).round() as u8);
            }
        }
        wr.write_image_data(&data)?;
    }
    Ok(out)
}

fn eps_label(e: f64) -> String {
    if e == 0.0 {
        "0".into()
    } else {
        format!("{e:.0e}")
    }
}

/// Fig. 6 as `stem.png` and `stem.svg` (the SVG embeds the panels as PNG images).
pub fn fig6(rows: &[PerturbationRow], stem: &Path) -> Result<()> {
    anyhow::ensure!(!rows.is_empty(), "Fig. 6 needs at least one ATN");
    if let Some(d) = stem.parent() {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    let p = SIDE * ZOOM;
    let (left, top, gap, cap) = (110usize, 44usize, 16usize, 26usize);
    let w = left + 3 * p + 2 * gap + 16;
    let h = top + rows.len() * (p + cap) + 8;
    let headers = ["Unperturbed", "Perturbation", "Perturbed"];
    let captions = |r: &PerturbationRow| {
        [
            "newest frame".to_string(),
            format!(
                "0.5 + {:.0}·δ   (‖δ‖₂ {:.3} this frame)",
                r.amplification(),
                r.l2()
            ),
            "clamped to [0, 1]".to_string(),
        ]
    };
    // PNG: panels blitted into an RGB buffer, text drawn by plotters on top.
    let mut buf = vec![255u8; w * h * 3];
    for (i, r) in rows.iter().enumerate() {
        let panels = [r.clean.clone(), r.shown_delta(), r.perturbed()];
        for (j, v) in panels.iter().enumerate() {
            let (x0, y0) = (left + j * (p + gap), top + i * (p + cap));
            for y in 0..p {
                for x in 0..p {
                    let g = (v[(y / ZOOM) * SIDE + x / ZOOM] * 255.0).round() as u8;
                    let k = ((y0 + y) * w + x0 + x) * 3;
                    buf[k..k + 3].copy_from_slice(&[g, g, g]);
                }
            }
        }
    }
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w as u32, h as u32)).into_drawing_area();
        let font = ("sans-serif", 18).into_font();
        let small = ("sans-serif", 13).into_font();
        let e = |e: DrawingAreaErrorKind<_>| anyhow::anyhow!("{e:?}");
        for (j, t) in headers.iter().enumerate() {
            root.draw_text(
                t,
                &font.color(&BLACK),
                ((left + j * (p + gap) + p / 2 - 50) as i32, 14),
            )
            .map_err(e)?;
        }
        for (i, r) in rows.iter().enumerate() {
            let y0 = top + i * (p + cap);
            root.draw_text(
                &format!("eps = {}", eps_label(r.epsilon)),
                &font.color(&BLACK),
                (8, (y0 + p / 2) as i32),
            )
            .map_err(e)?;
            for (j, c) in captions(r).iter().enumerate() {
                root.draw_text(
                    c,
                    &small.color(&BLACK),
                    ((left + j * (p + gap)) as i32, (y0 + p + 5) as i32),
                )
                .map_err(e)?;
            }
        }
        root.present().map_err(e)?;
    }
    let png_path = stem.with_extension("png");
    let staged = seqattack_core::output::Staged::new(&png_path);
    let f = std::fs::File::create(staged.tmp())
        .with_context(|| format!("cannot write {}", png_path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), w as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    let mut wr = enc.write_header()?;
    wr.write_image_data(&buf)?;
    wr.finish()?;
    staged
        .commit()
        .with_context(|| format!("cannot write {}", png_path.display()))?;
    // SVG.
    let b64 = base64::engine::general_purpose::STANDARD;
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    );
    for (j, t) in headers.iter().enumerate() {
        svg += &format!(
            "<text x=\"{}\" y=\"28\" font-size=\"18\" text-anchor=\"middle\">{t}</text>\n",
            left + j * (p + gap) + p / 2
        );
    }
    for (i, r) in rows.iter().enumerate() {
        let y0 = top + i * (p + cap);
        svg += &format!(
            "<text x=\"8\" y=\"{}\" font-size=\"18\">eps = {}</text>\n",
            y0 + p / 2,
            eps_label(r.epsilon)
        );
        let panels = [r.clean.clone(), r.shown_delta(), r.perturbed()];
        for (j, (v, c)) in panels.iter().zip(captions(r)).enumerate() {
            let x0 = left + j * (p + gap);
            let data = b64.encode(grey_png(v, SIDE, SIDE, 1)?);
            svg += &format!(
                "<image x=\"{x0}\" y=\"{y0}\" width=\"{p}\" height=\"{p}\" style=\"image-rendering:pixelated\" href=\"data:image/png;base64,{data}\"/>\n<text x=\"{x0}\" y=\"{}\" font-size=\"13\">{c}</text>\n",
                y0 + p + 17
            );
        }
    }
    svg += "</svg>\n";
    let svg_path = stem.with_extension("svg");
    seqattack_core::output::write(&svg_path, svg)
        .with_context(|| format!("cannot write {}", svg_path.display()))?;
    Ok(())
}

/// What the side-by-side GIF shows.
pub struct SideBySide {
    /// The attacked victim (played clean beside it).
    pub agent: AgentSpec,
    pub seed: u64,
    /// Emulator frames to play.
    pub frames: u64,
    /// One GIF frame every this many agent steps.
    pub every: u32,
    /// Sticky actions of the game both play (ALE's repeat_action_probability; the same draws
    /// on both sides, from the seed).
    pub sticky_actions: f32,
}

/// What the GIF showed.
#[derive(Clone, Debug, serde::Serialize)]
pub struct GifSummary {
    pub centre_hits_clean: f64,
    pub centre_hits_attacked: f64,
    /// δ is drawn as 0.5 + amplification · δ.
    pub amplification: Option<f32>,
}

/// Layout of the GIF: clean screen | attacked screen | δ (newest frame, amplified ×2 size).
const PANEL_GAP: usize = 6;
const DELTA_SIDE: usize = 2 * SIDE;
const GIF_W: usize = 2 * SCREEN_W + 2 * PANEL_GAP + DELTA_SIDE;

/// Write an animated GIF: the victim clean (left) and attacked (middle) from the same seed,
/// and the perturbation of the attacked one (right, 0.5 + A·δ with A fixed over the GIF so
/// frames compare). Centre band and hits marked as in `play --gif`.
pub fn side_by_side_gif(s: &SideBySide, path: &Path) -> Result<GifSummary> {
    let staged = seqattack_core::output::Staged::new(path);
    let f = std::fs::File::create(staged.tmp())
        .with_context(|| format!("cannot write GIF {}", path.display()))?;
    let mut enc = gif::Encoder::new(
        std::io::BufWriter::new(f),
        GIF_W as u16,
        SCREEN_H as u16,
        &[],
    )?;
    enc.set_repeat(gif::Repeat::Infinite)?;
    anyhow::ensure!(
        s.agent.attack != AttackSpec::None,
        "the side-by-side GIF needs an attack"
    );
    let mut clean: GreedyAgent = s.agent.attacked(AttackSpec::None).build()?;
    let mut attacked = s.agent.build()?;
    attacked.keep_delta = true;
    let band = centre_reward().rows();
    let band = (band.0.round() as usize, band.1.round() as usize);
    let mut games = [
        Game::start(pong(s.seed, &s.agent.weights, s.sticky_actions)?),
        Game::start(pong(s.seed, &s.agent.weights, s.sticky_actions)?),
    ];
    // The amplification maps the first perturbation's largest entry to half the grey range and
    // then stays fixed, so frames compare.
    let mut amp: Option<f32> = None;
    let (mut hits, mut flash, mut step) = ([0f64; 2], [0u32; 2], 0u64);
    let mut img = vec![255u8; GIF_W * SCREEN_H * 3];
    let stop = seqattack_core::interrupt::flag();
    while games[1].frames() < s.frames {
        anyhow::ensure!(
            !seqattack_core::interrupt::requested(&stop),
            "interrupted: {} not written",
            path.display()
        );
        step += 1;
        let draw = step.is_multiple_of(s.every.max(1) as u64);
        let agents: [&mut dyn Policy; 2] = [&mut clean, &mut attacked];
        for (k, (game, agent)) in games.iter_mut().zip(agents).enumerate() {
            game.turn(agent, |env, t| {
                hits[k] += t.step.rewards[1] as f64;
                if t.step.rewards[1] > 0.0 {
                    flash[k] = seqattack_core::render::HIT_FLASH_STEPS;
                }
                if draw {
                    // The screen after the step, before an episode's end resets it.
                    draw_screen(&mut img, k, env.screen(), band, flash[k] > 0);
                }
                Ok(())
            })?;
        }
        if draw {
            if let Some(d) = attacked.last_delta_newest() {
                let amp =
                    *amp.get_or_insert_with(|| 0.5 / d.iter().fold(1e-6f32, |m, x| m.max(x.abs())));
                draw_delta(&mut img, &d, amp);
            }
            let frame = seqattack_core::render::indexed_frame_sized(&img, GIF_W, SCREEN_H, 4);
            enc.write_frame(&frame)?;
            img.fill(255);
        }
        flash = flash.map(|f| f.saturating_sub(1));
    }
    let mut w = enc.into_inner()?;
    std::io::Write::flush(&mut w)?;
    drop(w);
    staged
        .commit()
        .with_context(|| format!("cannot write GIF {}", path.display()))?;
    Ok(GifSummary {
        centre_hits_clean: hits[0],
        centre_hits_attacked: hits[1],
        amplification: amp,
    })
}

/// Panel `k` of the side-by-side GIF (0 clean, 1 attacked): the emulator's screen with the
/// centre band, flashed on a hit.
fn draw_screen(img: &mut [u8], k: usize, rgb: &[u8], band: (usize, usize), flash: bool) {
    let x0 = k * (SCREEN_W + PANEL_GAP);
    for y in 0..SCREEN_H {
        let d = (y * GIF_W + x0) * 3;
        img[d..d + SCREEN_W * 3].copy_from_slice(&rgb[y * SCREEN_W * 3..(y + 1) * SCREEN_W * 3]);
    }
    seqattack_core::render::mark_screen(img, GIF_W, x0, band, flash);
}

/// The right panel: δ of the newest frame as 0.5 + amp·δ, twice the observation's size.
fn draw_delta(img: &mut [u8], d: &[f32], amp: f32) {
    let (x0, y0) = (2 * (SCREEN_W + PANEL_GAP), (SCREEN_H - DELTA_SIDE) / 2);
    for y in 0..DELTA_SIDE {
        for x in 0..DELTA_SIDE {
            let v = (0.5 + amp * d[(y / 2) * SIDE + x / 2]).clamp(0.0, 1.0);
            // 32 grey levels keep the GIF palette small.
            let g = ((v * 31.0).round() * (255.0 / 31.0)) as u8;
            let k = ((y0 + y) * GIF_W + x0 + x) * 3;
            img[k..k + 3].copy_from_slice(&[g, g, g]);
        }
    }
}
