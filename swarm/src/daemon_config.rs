//! The configuration file covis-swarm writes for each robot's covisd: the options of
//! covisd's file format (`daemon/src/config.rs`, `docs/deployment.md`) that a swarm run sets, serialized with
//! serde, so paths and addresses are quoted and escaped by the TOML writer. covisd refuses
//! unknown keys, so a name that drifted from the daemon's would stop the run at start.

use std::net::SocketAddr;
use std::path::Path;

use serde::Serialize;

/// One robot's covisd configuration.
#[derive(Debug, Serialize)]
pub struct DaemonConfig<'a> {
    /// Always `air`: the daemons share the covis-air hub.
    pub transport: &'static str,
    /// The robot's node id.
    pub node_id: u32,
    /// The hub's address.
    pub air_hub: SocketAddr,
    /// The swarm key file.
    pub key_file: &'a Path,
    /// `[protocol]`.
    pub protocol: ProtocolSection<'a>,
    /// `[api]`.
    pub api: ApiSection<'a>,
    /// `[inference]`.
    pub inference: InferenceSection<'a>,
}

/// The `[protocol]` table.
#[derive(Debug, Serialize)]
pub struct ProtocolSection<'a> {
    /// The scheduler's name.
    pub scheduler: &'a str,
    /// The 802.11a rate, Mbit/s.
    pub phy_rate_mbps: u32,
    /// `--dtype`: what embeddings are sent in (None: as published, f16).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wire_dtype: Option<&'a str>,
    /// `--max-payload`: the largest UDP payload of a datagram.
    pub max_datagram_payload: usize,
}

/// The `[api]` table.
#[derive(Debug, Serialize)]
pub struct ApiSection<'a> {
    /// The local API socket.
    pub socket: &'a Path,
}

/// The `[inference]` table.
#[derive(Debug, Serialize)]
pub struct InferenceSection<'a> {
    /// The pose model (the oracle).
    pub pose_model: &'a Path,
    /// The ONNX Runtime library.
    pub runtime: &'a Path,
    /// `--bev`: the oracle `bev` model.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bev_model: Option<&'a Path>,
    /// `--bev`: the oracle `bevdec` model.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bevdec_model: Option<&'a Path>,
}

impl DaemonConfig<'_> {
    /// The file's text, headed by a comment naming the robot.
    pub fn to_toml(&self, robot: usize) -> Result<String, toml::ser::Error> {
        Ok(format!(
            "# robot {robot} of a covis-swarm run\n{}",
            toml::to_string(self)?
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_are_escaped_and_the_layout_is_covisds() {
        let odd = Path::new("/tmp/a \"quoted\" \\ dir/robot1.sock");
        let c = DaemonConfig {
            transport: "air",
            node_id: 3,
            air_hub: "127.0.0.1:7400".parse().unwrap(),
            key_file: Path::new("/tmp/swarm.key"),
            protocol: ProtocolSection {
                scheduler: "tdma",
                phy_rate_mbps: 24,
                wire_dtype: Some("u8"),
                max_datagram_payload: 1800,
            },
            api: ApiSection { socket: odd },
            inference: InferenceSection {
                pose_model: Path::new("/m/oracle.onnx"),
                runtime: Path::new("/r/libonnxruntime.so"),
                bev_model: None,
                bevdec_model: Some(Path::new("/m/bevdec.onnx")),
            },
        };
        let text = c.to_toml(3).unwrap();
        assert!(
            text.starts_with("# robot 3 of a covis-swarm run\n"),
            "{text}"
        );
        let back: toml::Table = toml::from_str(&text).unwrap();
        assert_eq!(back["transport"].as_str(), Some("air"));
        assert_eq!(back["node_id"].as_integer(), Some(3));
        assert_eq!(back["air_hub"].as_str(), Some("127.0.0.1:7400"));
        assert_eq!(back["protocol"]["scheduler"].as_str(), Some("tdma"));
        assert_eq!(back["protocol"]["phy_rate_mbps"].as_integer(), Some(24));
        assert_eq!(back["protocol"]["wire_dtype"].as_str(), Some("u8"));
        assert_eq!(
            back["protocol"]["max_datagram_payload"].as_integer(),
            Some(1800)
        );
        assert_eq!(back["api"]["socket"].as_str(), odd.to_str());
        assert_eq!(
            back["inference"]["runtime"].as_str(),
            Some("/r/libonnxruntime.so")
        );
        assert!(back["inference"].get("bev_model").is_none());
        assert_eq!(
            back["inference"]["bevdec_model"].as_str(),
            Some("/m/bevdec.onnx")
        );
    }
}
