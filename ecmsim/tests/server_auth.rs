//! User/password authentication through standard Zenoh configuration (PROTOCOL.md §6).

mod common;

use std::time::Duration;

use common::ServerProcess;
use ecmsim::client::Client;
use ecmsim::net::ZenohArgs;

fn client_config(dir: &std::path::Path, user: &str, password: &str) -> std::path::PathBuf {
    let path = dir.join(format!("client-{user}-{password}.json5"));
    let text = format!(
        r#"{{ scouting: {{ multicast: {{ enabled: false }} }},
            transport: {{ auth: {{ usrpwd: {{ user: "{user}", password: "{password}" }} }} }} }}"#
    );
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn only_clients_with_a_valid_password_get_in() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("users.txt"), "trainer:s3cret\n").unwrap();
    let server_config = dir.path().join("server.json5");
    std::fs::write(
        &server_config,
        format!(
            r#"{{ scouting: {{ multicast: {{ enabled: false }} }},
                transport: {{ auth: {{ usrpwd: {{ user: "server", password: "server-pw",
                dictionary_file: "{}" }} }} }} }}"#,
            dir.path().join("users.txt").display()
        ),
    )
    .unwrap();
    let server = ServerProcess::start_with_client_config(
        &["--config", server_config.to_str().unwrap()],
        &client_config(dir.path(), "trainer", "s3cret"),
    );
    let connect = |user: &str, pw: &str| {
        let args = ZenohArgs {
            config: Some(client_config(dir.path(), user, pw)),
            ..ZenohArgs::connect_to(&server.endpoint)
        };
        Client::connect(&args, "default").and_then(|mut c| {
            c.timeout = Duration::from_secs(3);
            c.ping().map(|_| c)
        })
    };
    let good = connect("trainer", "s3cret").expect("the right password is let in");
    assert!(good.info().is_ok());
    assert!(
        connect("trainer", "wrong").is_err(),
        "a wrong password is refused"
    );
    assert!(
        connect("intruder", "s3cret").is_err(),
        "an unknown user is refused"
    );
}
