//! TLS through standard Zenoh configuration (PROTOCOL.md §6): certificates made here with
//! Debian's `openssl`; a client with the right CA gets in, one with another CA or speaking plain
//! TCP to the TLS port does not.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::ServerProcess;
use ecmsim::client::Client;
use ecmsim::net::ZenohArgs;

/// Runs `openssl` with whitespace-separated arguments (none here contains a space).
fn openssl(dir: &Path, args: &str) {
    let out = Command::new("openssl")
        .args(args.split_whitespace())
        .current_dir(dir)
        .output()
        .expect("openssl (Debian package openssl) runs");
    assert!(
        out.status.success(),
        "openssl {args}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A new P-256 key, unencrypted.
const NEW_KEY: &str = "-newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes";

/// A CA (`{name}-ca.pem`) and, signed by it, a certificate for 127.0.0.1 (`{name}-server.pem`,
/// key `{name}-server.key`).
fn make_ca_and_server_cert(dir: &Path, name: &str) {
    openssl(
        dir,
        &format!(
            "req -x509 {NEW_KEY} -keyout {name}-ca.key -out {name}-ca.pem -days 2 -subj /CN={name}-test-CA \
             -addext basicConstraints=critical,CA:TRUE -addext keyUsage=critical,keyCertSign,cRLSign"
        ),
    );
    openssl(
        dir,
        &format!("req {NEW_KEY} -keyout {name}-server.key -out {name}-server.csr -subj /CN=127.0.0.1"),
    );
    std::fs::write(
        dir.join(format!("{name}-ext.cnf")),
        "subjectAltName=IP:127.0.0.1,DNS:localhost\nbasicConstraints=CA:FALSE\nextendedKeyUsage=serverAuth\n",
    )
    .unwrap();
    openssl(
        dir,
        &format!(
            "x509 -req -in {name}-server.csr -CA {name}-ca.pem -CAkey {name}-ca.key -CAcreateserial \
             -out {name}-server.pem -days 2 -extfile {name}-ext.cnf"
        ),
    );
}

fn client_config(dir: &Path, ca: &str) -> std::path::PathBuf {
    let path = dir.join(format!("client-{ca}.json5"));
    let text = format!(
        r#"{{ scouting: {{ multicast: {{ enabled: false }} }},
            transport: {{ link: {{ tls: {{ root_ca_certificate: "{}" }} }} }} }}"#,
        dir.join(ca).display()
    );
    std::fs::write(&path, text).unwrap();
    path
}

fn try_connect(endpoint: &str, config: Option<std::path::PathBuf>) -> bool {
    let args = ZenohArgs {
        config,
        ..ZenohArgs::connect_to(endpoint)
    };
    Client::connect(&args, "default")
        .and_then(|mut c| {
            c.timeout = Duration::from_secs(3);
            c.info()
        })
        .is_ok()
}

#[test]
fn only_clients_trusting_the_servers_ca_get_in() {
    let dir = tempfile::tempdir().unwrap();
    make_ca_and_server_cert(dir.path(), "good");
    make_ca_and_server_cert(dir.path(), "other");
    let server_config = dir.path().join("server.json5");
    std::fs::write(
        &server_config,
        format!(
            r#"{{ scouting: {{ multicast: {{ enabled: false }} }},
                transport: {{ link: {{ tls: {{ listen_private_key: "{}", listen_certificate: "{}" }} }} }} }}"#,
            dir.path().join("good-server.key").display(),
            dir.path().join("good-server.pem").display()
        ),
    )
    .unwrap();
    let good = client_config(dir.path(), "good-ca.pem");
    let server = ServerProcess::start_tls(&["--config", server_config.to_str().unwrap()], &good);
    assert!(server.endpoint.starts_with("tls/"));
    assert!(
        try_connect(&server.endpoint, Some(good)),
        "the server's CA is trusted"
    );
    assert!(
        !try_connect(&server.endpoint, Some(client_config(dir.path(), "other-ca.pem"))),
        "a certificate from another CA is refused"
    );
    let plain = server.endpoint.replacen("tls/", "tcp/", 1);
    assert!(!try_connect(&plain, None), "plain TCP to the TLS port is refused");
}
