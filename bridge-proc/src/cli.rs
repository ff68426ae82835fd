//! The bridge process's settings as one type: `bridge-proc` parses its
//! command line into [`BridgeArgs`], and the launcher (`launch train
//! --listen`, `launch join`) writes it with [`BridgeArgs::to_args`], so a
//! flag is named in one place.

use crate::join::Join;
use crate::serve::Serve;

#[derive(Debug, Clone, PartialEq, clap::Parser)]
#[command(
    name = "bridge-proc",
    about = "The td3-dwa bridge between hosts over zenoh"
)]
pub enum BridgeArgs {
    /// The learner's end: listen for joining hosts.
    Serve(Serve),
    /// A joining host's end.
    Join(Join),
}

impl BridgeArgs {
    /// The command line that [`clap::Parser::parse_from`] reads back into
    /// these settings (the subcommand, then every flag).
    pub fn to_args(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        let mut put = |flag: &str, value: String| {
            out.push(format!("--{flag}"));
            out.push(value);
        };
        let insecure = match self {
            Self::Serve(s) => {
                put("run", s.run.clone());
                put("listen", s.listen.clone());
                put("dir", s.dir.display().to_string());
                put("hosts", s.hosts.join(","));
                for n in &s.tls_names {
                    put("tls-name", n.clone());
                }
                put("host-rate", s.host_rate.to_string());
                s.insecure
            }
            Self::Join(j) => {
                put("run", j.run.clone());
                put("local", j.local.clone());
                put("host", j.host.clone());
                put("connect", j.connect.clone());
                put("credentials", j.credentials.display().to_string());
                put("dir", j.dir.display().to_string());
                put("actors", j.actors.to_string());
                put("patience", j.patience.as_secs().to_string());
                j.insecure
            }
        };
        if insecure {
            out.push("--insecure".into());
        }
        let command = match self {
            Self::Serve(_) => "serve",
            Self::Join(_) => "join",
        };
        std::iter::once(command.to_string()).chain(out).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use std::time::Duration;

    fn back(a: &BridgeArgs) -> BridgeArgs {
        BridgeArgs::try_parse_from(std::iter::once("bridge-proc".to_string()).chain(a.to_args()))
            .unwrap()
    }

    #[test]
    fn settings_read_back_the_same() {
        let serve = Serve {
            run: "r".into(),
            listen: "tls/0.0.0.0:7447".into(),
            dir: "/tmp/runs/r".into(),
            hosts: vec!["a".into(), "b-2".into()],
            insecure: true,
            tls_names: vec!["learner.lan".into(), "10.0.0.5".into()],
            host_rate: 2.5,
        };
        let join = Join {
            run: "r".into(),
            local: "r-a".into(),
            host: "a".into(),
            connect: "tcp/10.0.0.5:7447".into(),
            credentials: "/tmp/a.toml".into(),
            insecure: false,
            dir: "/tmp/runs/r-a/learner".into(),
            actors: 3,
            patience: Duration::from_secs(90),
        };
        for a in [
            BridgeArgs::Serve(serve.clone()),
            BridgeArgs::Serve(Serve {
                insecure: false,
                tls_names: Vec::new(),
                ..serve
            }),
            BridgeArgs::Join(join.clone()),
            BridgeArgs::Join(Join {
                insecure: true,
                ..join
            }),
        ] {
            assert_eq!(back(&a), a);
        }
    }

    #[test]
    fn bad_flags_are_refused_by_name() {
        let parse = |extra: &[&str]| {
            BridgeArgs::try_parse_from(
                [
                    "bridge-proc",
                    "serve",
                    "--run",
                    "r",
                    "--listen",
                    "x",
                    "--dir",
                    "d",
                ]
                .iter()
                .chain(extra),
            )
            .map_err(|e| e.to_string())
        };
        assert!(parse(&["--hosts", "a"]).is_ok());
        let e = parse(&[]).unwrap_err();
        assert!(e.contains("--hosts"), "{e}");
        let e = parse(&["--hosts", "a", "--host-rate", "0"]).unwrap_err();
        assert!(e.contains("--host-rate"), "{e}");
        let e = BridgeArgs::try_parse_from([
            "bridge-proc",
            "join",
            "--run",
            "r",
            "--local",
            "l",
            "--host",
            "h",
            "--connect",
            "c",
            "--credentials",
            "f",
            "--dir",
            "d",
            "--patience",
            "soon",
        ])
        .unwrap_err()
        .to_string();
        assert!(e.contains("--patience"), "{e}");
    }
}
