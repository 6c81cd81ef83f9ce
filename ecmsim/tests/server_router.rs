//! Servers and clients that meet through an `ecmsim router` (the topology of docker-compose.yml):
//! real processes on loopback ports, the clients knowing only the router.

mod common;

use std::time::Duration;

use common::{RouterProcess, ServerProcess, eventually};
use ecmsim::client::Client;
use ecmsim::net::ZenohArgs;
use protocol::{CreateGroup, Reset};

#[test]
fn clients_reach_two_servers_through_one_router() {
    let router = RouterProcess::start();
    let a = ServerProcess::start(&["--connect", &router.endpoint, "--namespace", "a"]);
    let b = ServerProcess::start(&["--connect", &router.endpoint, "--namespace", "b"]);
    let via_router = |ns: &str| {
        let mut c = Client::connect(&ZenohArgs::connect_to(&router.endpoint), ns).expect("connect");
        c.timeout = Duration::from_secs(20);
        c
    };
    let (ca, cb) = (via_router("a"), via_router("b"));
    // The servers join the router asynchronously: wait until both answer through it.
    assert!(eventually(Duration::from_secs(30), || ca.ping().is_ok() && cb.ping().is_ok()));
    let (ia, ib) = (ca.info().unwrap(), cb.info().unwrap());
    assert_eq!((ia.namespace.as_str(), ib.namespace.as_str()), ("a", "b"));
    assert_ne!(ia.server_id, ib.server_id);

    // A full episode step through the router.
    let g = ca
        .create(&CreateGroup {
            num_envs: 3,
            split: Some("train".into()),
            width: Some(32),
            height: Some(24),
            seed: 5,
            ..Default::default()
        })
        .unwrap()
        .group;
    ca.reset(&Reset {
        group: g,
        ..Default::default()
    })
    .unwrap();
    let reply = ca.step(g, &[0.0; 18]).unwrap();
    let step = reply.step_reply().unwrap();
    assert_eq!(step.reward.shape, vec![3]);
    assert_eq!(step.obs.rgb.as_ref().unwrap().shape, vec![3, 24, 32, 3]);

    // The client's liveliness token also travels through the router: when the client goes, the
    // server frees its group.
    let observer = a.client();
    assert_eq!(observer.info().unwrap().load.groups, 1);
    drop(ca);
    assert!(
        eventually(Duration::from_secs(15), || observer.info().unwrap().load.groups
            == 0),
        "the group of a client gone from the router is freed:\n{}",
        a.log_text()
    );
    drop(b);
}

#[test]
fn servers_are_discovered_through_the_router_with_their_digests_and_capacity() {
    let router = RouterProcess::start();
    let a = ServerProcess::start(&["--connect", &router.endpoint, "--namespace", "a"]);
    let b = ServerProcess::start(&["--connect", &router.endpoint, "--namespace", "b"]);
    let session = ZenohArgs::connect_to(&router.endpoint)
        .open(ecmsim::net::Mode::Client)
        .expect("connect");
    let find = || ecmsim::discovery::discover(&session, Duration::from_secs(3)).expect("discover");
    assert!(eventually(Duration::from_secs(30), || find().len() == 2));
    let found = find();
    assert_eq!(
        found.iter().map(|s| s.namespace.as_str()).collect::<Vec<_>>(),
        ["a", "b"]
    );
    // The same scene set: the same digest for every split, on both.
    assert_eq!(found[0].info.split_digests, found[1].info.split_digests);
    assert!(found[0].info.split_digests.contains_key("train"));
    let total = found[0].info.limits.max_envs_total;
    assert_eq!(found[0].free_envs, total);

    // Capacity follows the load.
    let ca = a.client();
    let g = ca
        .create(&CreateGroup {
            num_envs: 5,
            split: Some("train".into()),
            width: Some(16),
            height: Some(16),
            ..Default::default()
        })
        .unwrap()
        .group;
    assert_eq!(find()[0].free_envs, total - 5);
    ca.close(g).unwrap();

    // A server that goes is no longer listed.
    drop(b);
    assert!(eventually(Duration::from_secs(15), || find().len() == 1));
    assert_eq!(find()[0].namespace, "a");

    // The CLI prints the same list.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_ecmsim"))
        .args(["servers", "--connect", &router.endpoint, "--json"])
        .output()
        .expect("ecmsim servers");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let listed: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(listed[0]["namespace"], "a");
    assert_eq!(listed.as_array().unwrap().len(), 1);
    // `--min` makes it a readiness check (the compose file's health check asks a server's own
    // endpoint): fewer servers is a failure that says so.
    let servers = |endpoint: &str, min: &str| {
        std::process::Command::new(env!("CARGO_BIN_EXE_ecmsim"))
            .args(["servers", "--connect", endpoint, "--min", min, "--wait-s", "5"])
            .output()
            .expect("ecmsim servers")
    };
    let direct = servers(&a.endpoint, "1");
    assert!(
        direct.status.success(),
        "{}",
        String::from_utf8_lossy(&direct.stderr)
    );
    let short = servers(&router.endpoint, "2");
    assert!(!short.status.success());
    assert!(
        String::from_utf8_lossy(&short.stderr).contains("1 live server(s), fewer than --min 2"),
        "{}",
        String::from_utf8_lossy(&short.stderr)
    );
}
