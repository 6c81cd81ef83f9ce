//! `ecmsim bench step`: env-steps/s and step latency over Zenoh on loopback, with the share of
//! the step spent outside rendering, and C clients against one client with C× the envs.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use ecmsim::client::Client;
use ecmsim::net::{Mode, ZenohArgs};
use ecmsim::render::RendererKind;
use ecmsim::server::{Server, ServerConfig};
use protocol::{CreateGroup, DepthEncoding, Reset};
use rand::{Rng, SeedableRng};
use serde::Serialize;

/// Arguments of `ecmsim bench step`.
#[derive(clap::Args)]
pub struct BenchStepArgs {
    /// Scene set: starts a server in this process on `--port` (else `--connect` to one).
    #[arg(long)]
    pub scenes: Option<PathBuf>,
    /// Endpoint of a running server.
    #[arg(long)]
    pub connect: Option<String>,
    /// Loopback port of the in-process server.
    #[arg(long, default_value_t = 7450)]
    pub port: u16,
    /// Concurrent clients (each with its own session and group).
    #[arg(long, default_value_t = 1)]
    pub clients: usize,
    /// Envs per client.
    #[arg(long, default_value_t = 64)]
    pub envs: u32,
    /// Seconds per measurement.
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// Image width.
    #[arg(long, default_value_t = 160)]
    pub width: u32,
    /// Image height.
    #[arg(long, default_value_t = 128)]
    pub height: u32,
    /// Depth on the wire.
    #[arg(long, value_enum, default_value_t = DepthArg::Float32)]
    pub depth: DepthArg,
    /// Renderer of the in-process server.
    #[arg(long, value_enum, default_value_t = RendererKind::Cpu)]
    pub renderer: RendererKind,
    /// Shared-memory pool of the in-process server (MiB; 0 = off, TCP only).
    #[arg(long, default_value_t = 256)]
    pub shm_pool_mib: usize,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// `--depth` values.
#[derive(Clone, Copy, clap::ValueEnum)]
pub enum DepthArg {
    /// float32 mm.
    Float32,
    /// uint16 (1/64 mm).
    Uint16,
    /// none.
    None,
}

#[derive(Serialize)]
struct Run {
    clients: usize,
    envs_per_client: u32,
    steps: usize,
    env_steps_per_s: f64,
    latency_ms_p50: f64,
    latency_ms_p99: f64,
    render_ms_p50: f64,
    outside_render_share_p50: f64,
    reply_mb: f64,
}

#[derive(Serialize)]
struct Report {
    ping_ms_p50: f64,
    ping_ms_p99: f64,
    width: u32,
    height: u32,
    depth: String,
    run: Run,
    /// One client with clients× the envs (only when clients > 1).
    baseline: Option<Run>,
    /// run.env_steps_per_s / baseline.env_steps_per_s.
    concurrent_vs_one: Option<f64>,
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// Runs the benchmark.
pub fn bench_step(args: &BenchStepArgs) -> Result<()> {
    let (endpoint, _server) = match (&args.scenes, &args.connect) {
        (Some(scenes), None) => {
            let endpoint = format!("tcp/127.0.0.1:{}", args.port);
            (
                endpoint.clone(),
                Some(start_server(scenes, &endpoint, args.renderer, args.shm_pool_mib)?),
            )
        }
        (None, Some(c)) => (c.clone(), None),
        _ => bail!("give exactly one of --scenes (in-process server) and --connect"),
    };
    let connect = || -> Result<Client> {
        let mut last = None;
        for _ in 0..50 {
            match Client::connect(
                &ZenohArgs::connect_to(&endpoint),
                protocol::keys::DEFAULT_NAMESPACE,
            )
            .and_then(|c| c.ping().map(|_| c))
            {
                Ok(c) => return Ok(c),
                Err(e) => last = Some(e),
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        Err(anyhow::anyhow!(
            "no server at {endpoint}: {}",
            last.map(|e| e.to_string()).unwrap_or_default()
        ))
    };
    let probe = connect()?;
    let mut pings: Vec<f64> = (0..1000)
        .map(|_| {
            let t = Instant::now();
            probe.ping().map(|_| t.elapsed().as_secs_f64() * 1e3)
        })
        .collect::<Result<_, _>>()?;
    let depth = match args.depth {
        DepthArg::Float32 => DepthEncoding::Float32,
        DepthArg::Uint16 => DepthEncoding::Uint16,
        DepthArg::None => DepthEncoding::None,
    };
    let run = measure(&connect, args, args.clients, args.envs, depth)?;
    let baseline = (args.clients > 1)
        .then(|| measure(&connect, args, 1, args.envs * args.clients as u32, depth))
        .transpose()?;
    let report = Report {
        ping_ms_p50: percentile(&mut pings, 0.5),
        ping_ms_p99: percentile(&mut pings, 0.99),
        width: args.width,
        height: args.height,
        depth: format!("{depth:?}").to_lowercase(),
        concurrent_vs_one: baseline.as_ref().map(|b| run.env_steps_per_s / b.env_steps_per_s),
        run,
        baseline,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "ping round trip p50 {:.3} ms, p99 {:.3} ms",
            report.ping_ms_p50, report.ping_ms_p99
        );
        for (name, r) in [("run", Some(&report.run)), ("baseline", report.baseline.as_ref())] {
            let Some(r) = r else { continue };
            println!(
                "{name}: {} client(s) x {} envs at {}x{} ({} depth): {:.0} env-steps/s, latency p50 {:.2} ms p99 {:.2} ms, render p50 {:.2} ms, outside render {:.1} %, reply {:.2} MB",
                r.clients,
                r.envs_per_client,
                report.width,
                report.height,
                report.depth,
                r.env_steps_per_s,
                r.latency_ms_p50,
                r.latency_ms_p99,
                r.render_ms_p50,
                100.0 * r.outside_render_share_p50,
                r.reply_mb
            );
        }
        if let Some(x) = report.concurrent_vs_one {
            println!("concurrent / one client: {:.3}", x);
        }
    }
    Ok(())
}

fn start_server(
    scenes: &std::path::Path,
    endpoint: &str,
    renderer: RendererKind,
    shm_pool_mib: usize,
) -> Result<Arc<AtomicBool>> {
    let server = Arc::new(Server::new(ServerConfig {
        scenes: scenes.to_owned(),
        renderer,
        shm_pool_bytes: (shm_pool_mib > 0).then_some(shm_pool_mib << 20),
        ..ServerConfig::default()
    })?);
    let z = ZenohArgs {
        listen: vec![endpoint.to_owned()],
        shm_pool_mib: Some(shm_pool_mib),
        ..Default::default()
    };
    let session = z
        .open(Mode::Peer)
        .map_err(anyhow::Error::msg)
        .context("server session")?;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    std::thread::spawn(move || {
        if let Err(e) = server.run(&session, flag) {
            tracing::error!("server: {e}");
        }
    });
    Ok(stop)
}

fn measure(
    connect: &dyn Fn() -> Result<Client>,
    args: &BenchStepArgs,
    clients: usize,
    envs: u32,
    depth: DepthEncoding,
) -> Result<Run> {
    let conns: Vec<Client> = (0..clients).map(|_| connect()).collect::<Result<_>>()?;
    let seconds = args.seconds;
    let results = std::thread::scope(|s| {
        let handles: Vec<_> = conns
            .iter()
            .enumerate()
            .map(|(k, c)| {
                s.spawn(move || -> Result<(Vec<f64>, Vec<f64>, usize)> {
                    let g = c.create(&CreateGroup {
                        num_envs: envs.into(),
                        split: Some("train".into()),
                        width: Some(args.width.into()),
                        height: Some(args.height.into()),
                        depth: Some(depth),
                        seed: k as u64,
                        ..Default::default()
                    })?;
                    c.reset(&Reset {
                        group: g.group,
                        ..Default::default()
                    })?;
                    let mut rng = rand_pcg::Pcg64::seed_from_u64(k as u64);
                    let (mut lat, mut render, mut bytes) = (Vec::new(), Vec::new(), 0);
                    let t0 = Instant::now();
                    // Warm-up steps are measured too but dropped below.
                    while t0.elapsed().as_secs_f64() < seconds || lat.len() < 5 {
                        let actions: Vec<f32> = (0..envs * 6).map(|_| rng.random_range(-0.5..0.5)).collect();
                        let t = Instant::now();
                        let p = c.step(g.group, &actions)?;
                        let r = p.step_reply()?;
                        lat.push(t.elapsed().as_secs_f64() * 1e3);
                        render.push(r.timing.render_ms);
                        bytes = p.len();
                    }
                    c.close(g.group)?;
                    Ok((lat, render, bytes))
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("client thread"))
            .collect::<Vec<_>>()
    });
    let (mut lat, mut render, mut shares, mut steps, mut bytes) = (Vec::new(), Vec::new(), Vec::new(), 0, 0);
    let mut rate = 0.0;
    for r in results {
        let (l, rd, b) = r?;
        let skip = 2.min(l.len() - 1);
        let time: f64 = l[skip..].iter().sum::<f64>() / 1e3;
        rate += (l.len() - skip) as f64 * f64::from(envs) / time;
        steps += l.len() - skip;
        for (a, b) in l[skip..].iter().zip(&rd[skip..]) {
            shares.push(1.0 - b / a);
        }
        lat.extend_from_slice(&l[skip..]);
        render.extend_from_slice(&rd[skip..]);
        bytes = b;
    }
    Ok(Run {
        clients,
        envs_per_client: envs,
        steps,
        env_steps_per_s: rate,
        latency_ms_p50: percentile(&mut lat, 0.5),
        latency_ms_p99: percentile(&mut lat, 0.99),
        render_ms_p50: percentile(&mut render, 0.5),
        outside_render_share_p50: percentile(&mut shares, 0.5),
        reply_mb: bytes as f64 / 1e6,
    })
}
