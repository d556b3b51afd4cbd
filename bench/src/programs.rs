//! `dataflow bench <name>`: benchmark programs that write `target/bench/<name>.json`.
//!
//! `transport`: 1280x720 RGB + f32 depth frames (one 6.5 MB frame body each) from this
//! process to a child process over iceoryx2 and over Zenoh loopback, in the same run. The
//! child timestamps each frame on arrival against the frame header's publish time (one
//! machine, one clock) and acknowledges it, so frames are not queued behind each other.

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context as _, Result, anyhow, bail};
use dataflow_api::frame::{FRAME_HEADER_LEN, FrameHeader};

use dataflow_runtime::transport::{self, ServiceShape};

/// Where benchmark summaries go.
pub fn out_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR").map(PathBuf::from).unwrap_or_else(|| PathBuf::from("target")).join("bench")
}

pub fn write_summary(name: &str, value: &serde_json::Value) -> Result<PathBuf> {
    let dir = out_dir();
    std::fs::create_dir_all(&dir)?;
    let path = dir.join(format!("{name}.json"));
    std::fs::write(&path, serde_json::to_vec_pretty(value)?)?;
    Ok(path)
}

pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

const WIDTH: usize = 1280;
const HEIGHT: usize = 720;

fn frame_body_len() -> usize {
    16 + WIDTH * HEIGHT * 3 + 16 + WIDTH * HEIGHT * 4
}

/// Runs the transport benchmark; `frames` per transport. The three series run in one process,
/// one after another, on the same frames: iceoryx2, Zenoh over loopback, and Zenoh across a
/// veth pair into a network namespace (another "machine" on this host; needs root, and says
/// why it did not run otherwise).
pub fn transport(frames: usize) -> Result<serde_json::Value> {
    let len = frame_body_len();
    let ice = measure(Mode::Iceoryx2, frames, len)?;
    let zen = measure(Mode::Zenoh, frames, len)?;
    let veth = match Veth::new() {
        Ok(v) => Some(measure(Mode::Veth(&v), frames, len)?),
        Err(e) => {
            eprintln!("bench transport: the veth series did not run: {e:#}");
            None
        }
    };
    let series = |s: &Series| {
        let mut sorted = s.latencies_us.clone();
        sorted.sort_by(f64::total_cmp);
        (percentile(&sorted, 0.5), percentile(&sorted, 0.99), s.frames_per_s)
    };
    let (ice_p50, ice_p99, ice_fps) = series(&ice);
    let (zen_p50, zen_p99, zen_fps) = series(&zen);
    let mut out = serde_json::json!({
        "payload_bytes": len + FRAME_HEADER_LEN,
        "frames": frames,
        "iceoryx2_p50_us": ice_p50,
        "iceoryx2_p99_us": ice_p99,
        "iceoryx2_frames_per_s": ice_fps,
        "zenoh_p50_us": zen_p50,
        "zenoh_p99_us": zen_p99,
        "zenoh_frames_per_s": zen_fps,
        "ratio_p50": zen_p50 / ice_p50,
        "measure": "one-way latency from publish (frame header time, set just before send) to arrival in the subscriber process; payload written before the clock starts. frames_per_s: frames sent one at a time, each after the previous one's ack (one frame in flight), so a lower bound of the rate the transport sustains",
    });
    match veth {
        Some(v) => {
            let (p50, p99, fps) = series(&v);
            out["veth_zenoh_p50_us"] = p50.into();
            out["veth_zenoh_p99_us"] = p99.into();
            out["veth_zenoh_frames_per_s"] = fps.into();
            out["ratio_veth_to_zenoh_loopback_p50"] = (p50 / zen_p50).into();
            out["veth"] = "Zenoh across a veth pair: this process's router on the host end, the subscriber in a network namespace on the other end (its own network stack; only loopback and the pair)".into();
        }
        None => out["veth"] = "not run: creating a network namespace needs root and iproute2".into(),
    }
    Ok(out)
}

#[derive(Clone, Copy, Debug)]
enum Mode<'a> {
    Iceoryx2,
    Zenoh,
    /// Zenoh, the subscriber in the namespace of a veth pair.
    Veth(&'a Veth),
}

/// A veth pair from this host's network namespace into a new one; removed on drop.
#[derive(Debug)]
pub struct Veth {
    namespace: String,
    host_ip: String,
}

impl Veth {
    fn new() -> Result<Veth> {
        let ip = |args: &[&str]| -> Result<()> {
            let o = Command::new("ip").args(args).output().context("cannot run `ip` (iproute2)")?;
            if !o.status.success() {
                bail!("`ip {}`: {}", args.join(" "), String::from_utf8_lossy(&o.stderr).trim());
            }
            Ok(())
        };
        let id = std::process::id() % 100_000;
        let (namespace, host_if, ns_if) = (format!("dfb{id}"), format!("dfb{id}h"), format!("dfb{id}n"));
        let subnet = format!("10.214.{}", id % 250);
        let _ = Command::new("ip").args(["netns", "del", &namespace]).output();
        let _ = Command::new("ip").args(["link", "del", &host_if]).output();
        ip(&["netns", "add", &namespace])?;
        let v = Veth { namespace: namespace.clone(), host_ip: format!("{subnet}.1") };
        ip(&["link", "add", &host_if, "type", "veth", "peer", "name", &ns_if])?;
        ip(&["link", "set", &ns_if, "netns", &namespace])?;
        ip(&["addr", "add", &format!("{subnet}.1/24"), "dev", &host_if])?;
        ip(&["-n", &namespace, "addr", "add", &format!("{subnet}.2/24"), "dev", &ns_if])?;
        ip(&["link", "set", &host_if, "up"])?;
        ip(&["-n", &namespace, "link", "set", "lo", "up"])?;
        ip(&["-n", &namespace, "link", "set", &ns_if, "up"])?;
        Ok(v)
    }
}

impl Drop for Veth {
    fn drop(&mut self) {
        // Deleting the namespace deletes its end of the pair, and so the pair.
        let _ = Command::new("ip").args(["netns", "del", &self.namespace]).output();
    }
}

/// One measured series.
struct Series {
    latencies_us: Vec<f64>,
    frames_per_s: f64,
}

fn measure(mode: Mode, frames: usize, len: usize) -> Result<Series> {
    let id = format!("bench{}x{:x}", std::process::id(), transport::now_ns() & 0xffffff);
    let exe = std::env::current_exe()?;
    let endpoint = match mode {
        Mode::Veth(v) => format!("tcp/{}:{}", v.host_ip, transport::free_loopback_port()?),
        _ => format!("tcp/127.0.0.1:{}", transport::free_loopback_port()?),
    };
    // Zenoh: this process is the router, the child a client (as in a graph run).
    let session = if matches!(mode, Mode::Zenoh | Mode::Veth(_)) {
        Some(transport::zenoh_open(transport::zenoh_router_config(std::slice::from_ref(&endpoint), &[], None)?)?)
    } else {
        None
    };
    let mut command = match mode {
        Mode::Veth(v) => {
            let mut c = Command::new("ip");
            c.args(["netns", "exec", &v.namespace]).arg(exe);
            c
        }
        _ => Command::new(exe),
    };
    let mut child = command
        .args([
            "__bench-peer",
            if matches!(mode, Mode::Iceoryx2) { "iceoryx2" } else { "zenoh" },
            &id,
            &endpoint,
            &frames.to_string(),
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()?;
    let mut lines = BufReader::new(child.stdout.take().expect("piped")).lines();
    let ready = lines.next().ok_or_else(|| anyhow!("bench peer exited"))??;
    if ready != "ready" {
        bail!("bench peer said `{ready}`");
    }
    let shape = ServiceShape { max_subscribers: 2, buffer_size: 2, overflow: false };
    let node = transport::ice_node("bench-pub")?;
    let mut payload = vec![0u8; len];
    for (i, b) in payload.iter_mut().enumerate() {
        *b = (i * 31 % 251) as u8;
    }
    let ice_pub = if matches!(mode, Mode::Iceoryx2) {
        Some(transport::ice_publisher(&node, &format!("{id}/frames"), shape)?)
    } else {
        None
    };
    let ack_sub = transport::ice_subscriber(&node, &format!("{id}/acks"), shape)?;
    let zen_pub = match &session {
        Some(s) => {
            let p = transport::zenoh_publisher(s, &format!("{id}/frames"))?;
            transport::zenoh_wait_matched(&p, Duration::from_secs(10));
            Some(p)
        }
        None => None,
    };
    // Let the child's subscriber connect.
    std::thread::sleep(Duration::from_millis(200));
    let warmup = 5;
    let mut timed_from = Instant::now();
    for seq in 0..(frames + warmup) as u64 {
        if seq == warmup as u64 {
            timed_from = Instant::now();
        }
        match (&ice_pub, &zen_pub) {
            (Some(p), _) => {
                // Loan and fill first, then stamp and send: the clock covers the transfer only.
                let mut sample = p.loan_slice_uninit(FRAME_HEADER_LEN + len).map_err(|e| anyhow!("{e:?}"))?;
                let buf = sample.payload_mut();
                for (dst, src) in buf[FRAME_HEADER_LEN..].iter_mut().zip(&payload) {
                    dst.write(*src);
                }
                let header = FrameHeader { kind: 0, flags: 0, seq, publish_time_ns: transport::now_ns() };
                let mut h = [0u8; FRAME_HEADER_LEN];
                header.write(&mut h);
                for (dst, src) in buf[..FRAME_HEADER_LEN].iter_mut().zip(h) {
                    dst.write(src);
                }
                // SAFETY: every byte written above.
                unsafe { sample.assume_init() }.send().map_err(|e| anyhow!("{e:?}"))?;
            }
            (None, Some(z)) => {
                use zenoh::Wait;
                let mut frame = Vec::with_capacity(FRAME_HEADER_LEN + len);
                frame.resize(FRAME_HEADER_LEN, 0);
                frame.extend_from_slice(&payload);
                FrameHeader { kind: 0, flags: 0, seq, publish_time_ns: transport::now_ns() }
                    .write(&mut frame[..FRAME_HEADER_LEN]);
                z.put(frame).wait().map_err(|e| anyhow!("{e}"))?;
            }
            _ => unreachable!(),
        }
        // Wait for the ack.
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if ack_sub.receive().map_err(|e| anyhow!("{e:?}"))?.is_some() {
                break;
            }
            if Instant::now() > deadline {
                bail!("{mode:?}: no ack for frame {seq}");
            }
            std::thread::yield_now();
        }
    }
    let timed_s = timed_from.elapsed().as_secs_f64();
    let mut latencies = Vec::new();
    for line in lines {
        let line = line?;
        if let Some(v) = line.strip_prefix("latency_us ") {
            latencies.push(v.parse::<f64>()?);
        }
    }
    let status = child.wait()?;
    if !status.success() {
        bail!("bench peer failed: {status}");
    }
    Ok(Series { latencies_us: latencies.split_off(warmup.min(latencies.len())), frames_per_s: frames as f64 / timed_s })
}

/// The child side of the transport benchmark.
pub fn transport_peer(mode: &str, id: &str, endpoint: &str, frames: usize) -> Result<()> {
    let shape = ServiceShape { max_subscribers: 2, buffer_size: 2, overflow: false };
    let node = transport::ice_node("bench-sub")?;
    let ack = transport::ice_publisher(&node, &format!("{id}/acks"), shape)?;
    let total = frames + 5;
    let mut out = std::io::stdout().lock();
    let mut lat = Vec::with_capacity(total);
    let check = |frame: &[u8]| -> Result<u64> {
        let (h, body) = FrameHeader::parse(frame)?;
        let arrived = transport::now_ns();
        if body.len() != frame_body_len() || body[12345] != (12345 * 31 % 251) as u8 {
            bail!("frame {} damaged", h.seq);
        }
        Ok(arrived.saturating_sub(h.publish_time_ns))
    };
    match mode {
        "iceoryx2" => {
            let sub = transport::ice_subscriber(&node, &format!("{id}/frames"), shape)?;
            writeln!(out, "ready")?;
            out.flush()?;
            while lat.len() < total {
                if let Some(s) = sub.receive().map_err(|e| anyhow!("{e:?}"))? {
                    lat.push(check(s.payload())?);
                    transport::ice_publish(
                        &ack,
                        &FrameHeader { kind: 0, flags: 0, seq: 0, publish_time_ns: 0 },
                        0,
                        &mut |_| {},
                    )?;
                } else {
                    std::hint::spin_loop();
                }
            }
        }
        "zenoh" => {
            let session = transport::zenoh_open(transport::zenoh_client_config(&[endpoint.to_string()])?)?;
            let (tx, rx) = std::sync::mpsc::channel();
            let stamp_tx = tx.clone();
            use zenoh::Wait;
            let _sub = session
                .declare_subscriber(format!("{id}/frames"))
                .callback(move |sample| {
                    let arrived = transport::now_ns();
                    let _ = stamp_tx.send((arrived, sample.payload().to_bytes().into_owned()));
                })
                .wait()
                .map_err(|e| anyhow!("{e}"))?;
            drop(tx);
            writeln!(out, "ready")?;
            out.flush()?;
            while lat.len() < total {
                let (arrived, frame) = rx.recv_timeout(Duration::from_secs(20)).context("zenoh frame")?;
                let (h, _) = FrameHeader::parse(&frame)?;
                check(&frame)?;
                lat.push(arrived.saturating_sub(h.publish_time_ns));
                transport::ice_publish(
                    &ack,
                    &FrameHeader { kind: 0, flags: 0, seq: 0, publish_time_ns: 0 },
                    0,
                    &mut |_| {},
                )?;
            }
        }
        other => bail!("unknown bench mode {other}"),
    }
    for l in lat {
        writeln!(out, "latency_us {}", l as f64 / 1000.0)?;
    }
    Ok(())
}

/// `planner` with rendering: the same optimisation as `dataflow_planner::bench` (its map, its
/// X_free, g at the object's front), plus the Obstacle Map+ of every round (arrows, "A", fan,
/// the 20 numbered candidates) encoded to PNG, as the VLM would be shown it. Instant ranker.
/// Returns the median time, ms.
pub fn planner_with_render(runs: usize) -> Result<f64> {
    let mut times = Vec::with_capacity(runs);
    for seed in 0..runs as u64 {
        let t = Instant::now();
        optimise_with_maps(seed, dataflow_projection::labels::LabelLayout::Placed, |_, map| {
            std::hint::black_box(map.canvas.encode_png().map_err(|e| anyhow!("{e}"))?);
            Ok(())
        })?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    Ok(percentile(&times, 0.5))
}

/// The labels of the same optimisations' Obstacle Maps+, per round: how many are covered by
/// another drawing when numbers are drawn at their points (as before) and when placed. Placed
/// maps that fail the legibility check are an error of the renderer, so "placed" is 0 or the
/// bench fails.
pub fn planner_label_coverage(runs: usize) -> Result<serde_json::Value> {
    use dataflow_projection::labels::LabelLayout;
    let mut per_round: Vec<[Vec<usize>; 2]> = Vec::new();
    let mut shown = 0;
    for seed in 0..runs as u64 {
        for (slot, layout) in [LabelLayout::AtPoints, LabelLayout::Placed].into_iter().enumerate() {
            optimise_with_maps(seed, layout, |round, map| {
                let r = round as usize - 1;
                if per_round.len() <= r {
                    per_round.resize_with(r + 1, Default::default);
                }
                per_round[r][slot].push(map.labels.covered());
                shown = shown.max(map.labels.shown);
                Ok(())
            })?;
        }
    }
    let mean = |v: &[usize]| v.iter().sum::<usize>() as f64 / v.len().max(1) as f64;
    let rounds: Vec<serde_json::Value> = per_round
        .iter()
        .enumerate()
        .map(|(r, [before, placed])| {
            serde_json::json!({
                "round": r + 1,
                "maps": before.len(),
                "covered_at_points_mean": mean(before),
                "covered_at_points_max": before.iter().max(),
                "covered_placed_max": placed.iter().max(),
            })
        })
        .collect();
    Ok(serde_json::json!({
        "what": "labels (arrow numbers, \"A\", 20 candidates) whose disc another drawing covers, per Obstacle Map+ of each round; at_points = numbers at their points in index order (before), placed = the renderer's layout",
        "labels_per_map": shown,
        "optimisations": runs,
        "rounds": rounds,
    }))
}

/// One optimisation of the planner bench with its Obstacle Map+ rendered in each round.
fn optimise_with_maps(
    seed: u64,
    labels: dataflow_projection::labels::LabelLayout,
    mut on_round: impl FnMut(u32, &dataflow_projection::obstacle_map::MapRendering) -> Result<()>,
) -> Result<()> {
    use dataflow_api::geometry::GridFrame;
    use dataflow_api::messages::planning::CandidateRanking;
    use dataflow_api::messages::sensor::Pose2;
    use dataflow_planner::sampler::{Next, Sampler, SamplerConfig};
    use dataflow_projection::affordance_rgb::ArrowDrawing;
    use dataflow_projection::arrows::{ArrowLayoutConfig, ArrowScene, layout_arrows};
    use dataflow_projection::obstacle_map::{MapOverlay, MapStyle, render_obstacle_map};

    let map = dataflow_planner::bench::bench_map();
    let x_free = dataflow_planner::bench::bench_x_free(&map);
    let frame = GridFrame::of(&map);
    // The bench map's target object is the box [4.4, 5.6] x [5.7, 6.3].
    let footprint: Vec<_> = (0..frame.len())
        .map(|i| frame.cell_at(i))
        .filter(|c| {
            let [x, y] = frame.cell_center(*c);
            map.cells[frame.index(*c)] == 100 && (4.4..=5.6).contains(&x) && (5.7..=6.3).contains(&y)
        })
        .collect();
    let centroid = [5.0, 6.0];
    let g = [5.0, 5.68];
    let base = Pose2 { x: 5.0, y: 4.5, yaw: std::f64::consts::FRAC_PI_2 };
    let scene = ArrowScene { centroid, footprint: &footprint, occupancy: &map, heading_yaw: base.yaw };
    let arrows = layout_arrows(&scene, &ArrowLayoutConfig::default()).map_err(|e| anyhow!("{e}"))?;
    let style = MapStyle { labels, ..MapStyle::default() };
    let preferred = [5.0, 4.9];
    let mut sampler = Sampler::new(SamplerConfig::default()).map_err(|e| anyhow!("{e}"))?;
    let mut set = sampler.start(g, &x_free, seed).map_err(|e| anyhow!("{e}"))?;
    loop {
        let labelled: Vec<(u32, [f64; 2])> = set.candidates.iter().map(|c| (c.index, [c.x, c.y])).collect();
        let overlay = MapOverlay {
            projection: true,
            drawing: ArrowDrawing { numbered: true, selected: Some(12) },
            fan_half_angle: 60f64.to_radians(),
            candidates: &labelled,
        };
        let rendering = render_obstacle_map(&scene, &base, &arrows, &overlay, &style).map_err(|e| anyhow!("{e}"))?;
        on_round(set.round, &rendering)?;
        let mut order: Vec<usize> = (0..set.candidates.len()).collect();
        let d = |i: usize| (set.candidates[i].x - preferred[0]).hypot(set.candidates[i].y - preferred[1]);
        order.sort_by(|&a, &b| d(a).total_cmp(&d(b)));
        let ranking = CandidateRanking {
            optimisation: set.optimisation,
            round: set.round,
            ranked: order.iter().take(set.ranking_size as usize).map(|&i| set.candidates[i].index).collect(),
            backend: Some("bench-instant".into()),
        };
        match sampler.on_ranking(&ranking).map_err(|e| anyhow!("{e}"))?.next {
            Next::Round(s) => set = s,
            Next::Done(_) => return Ok(()),
        }
    }
}
