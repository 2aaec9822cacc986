//! The live path without a sound card: a JACK server with the dummy backend (started by
//! scripts/test.sh), a JACK client in this test playing speech into `facecast live`'s input, and
//! the frames received over OSC.

mod common;

use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::model_dir;
use facecast_protocol::osc::{Decoder, OscConfig};
use facecast_protocol::Recording;

#[test]
fn live_jack_input_streams_frames_over_osc() {
    let (client, _) =
        jack::Client::new("facecast_test_player", jack::ClientOptions::NO_START_SERVER)
            .expect("no JACK server: start one (scripts/test.sh starts `jackd -d dummy`)");
    let rate = client.sample_rate();
    let (bundle, wav) = model_dir("jack");
    let dir = bundle.parent().unwrap().to_path_buf();

    // The speech, at the server's rate, played once into facecast's input.
    let clip = facecast_engine::audio::read_audio(&wav).unwrap();
    let mono = facecast_engine::audio::to_mono(&clip, Default::default()).unwrap();
    let speech =
        Arc::new(facecast_engine::audio::resample_offline(&mono, clip.sample_rate, rate).unwrap());
    let played = Arc::new(AtomicUsize::new(0));
    let mut out = client
        .register_port("out", jack::AudioOut::default())
        .unwrap();
    let (sp, pl) = (speech.clone(), played.clone());
    let process = jack::contrib::ClosureProcessHandler::new(
        move |_: &jack::Client, ps: &jack::ProcessScope| {
            let buf = out.as_mut_slice(ps);
            let at = pl.load(Ordering::Relaxed);
            for (i, v) in buf.iter_mut().enumerate() {
                *v = sp.get(at + i).copied().unwrap_or(0.0);
            }
            pl.store(at + buf.len(), Ordering::Relaxed);
            jack::Control::Continue
        },
    );

    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_secs(4))).unwrap();
    let port = rx.local_addr().unwrap().port();
    let receiver = std::thread::spawn(move || {
        let mut dec = Decoder::new(OscConfig::flame().decoder()).unwrap();
        let mut buf = vec![0u8; 65_536];
        let mut got = vec![];
        while let Ok(n) = rx.recv(&mut buf) {
            if let Ok(Some(f)) = dec.push(&buf[..n]) {
                got.push(f.frame);
            }
        }
        got
    });
    let rec = dir.join("live.json");
    let stats = dir.join("live-stats.json");
    let child = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args(["live", "--host", "jack", "--duration", "4", "--quiet"])
        .args(["--to", &format!("flame@127.0.0.1:{port}")])
        .args(["--model", bundle.to_str().unwrap()])
        .args([
            "--record",
            rec.to_str().unwrap(),
            "--stats",
            stats.to_str().unwrap(),
        ])
        .env("JACK_NO_START_SERVER", "1")
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();

    // Wait for facecast's input port, then start playing into it.
    let active = client.activate_async((), process).unwrap();
    let t0 = Instant::now();
    let port_name = loop {
        let ports = active.as_client().ports(
            Some(&format!("cpal_client_{pid}")),
            None,
            jack::PortFlags::IS_INPUT,
        );
        if let Some(p) = ports.into_iter().next() {
            break p;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "facecast never opened a JACK input"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    played.store(0, Ordering::Relaxed);
    // The port is listed a moment before its client is active and it can be connected (under
    // load that moment can be long): try again for a while.
    let t1 = Instant::now();
    while let Err(e) = active
        .as_client()
        .connect_ports_by_name("facecast_test_player:out", &port_name)
    {
        assert!(
            t1.elapsed() < Duration::from_secs(5),
            "cannot connect to {port_name}: {e}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }

    let output = child.wait_with_output().unwrap();
    assert!(
        output.status.success(),
        "facecast live failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    drop(active);
    let got = receiver.join().unwrap();
    let recorded = Recording::load(&rec).unwrap();
    let st: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    // About 4 s at 30 fps (the stream starts when the device does, so allow slack).
    let n = recorded.frames().len();
    assert!(
        (90..=130).contains(&n),
        "{n} frames for a 4 s run; stats {st}"
    );
    assert_eq!(got.len(), n, "every recorded frame arrived over OSC");
    for (i, f) in got.iter().enumerate() {
        assert_eq!(f.index(), i as u64);
        assert_eq!(f.values(), recorded.frames()[i].values());
    }
    assert!(
        st["latency_ms_p50"].as_f64().is_some(),
        "no latency measured: {st}"
    );
    assert_eq!(st["stopped_by"], "--duration reached", "{st}");
    assert!(
        played.load(Ordering::Relaxed) >= speech.len(),
        "the speech was not played"
    );
}

#[test]
fn a_vanishing_device_stops_cleanly_and_keeps_the_frames() {
    // A JACK server of our own, so killing it does not disturb the other tests.
    let (name, mut server) = own_jack_server();
    let (bundle, _) = model_dir("vanish");
    let dir = bundle.parent().unwrap().to_path_buf();
    let (rec, stats) = (dir.join("v.json"), dir.join("v-stats.json"));
    let child = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args([
            "live",
            "--host",
            "jack",
            "--quiet",
            "--model",
            bundle.to_str().unwrap(),
        ])
        .args([
            "--record",
            rec.to_str().unwrap(),
            "--stats",
            stats.to_str().unwrap(),
        ])
        .env("JACK_NO_START_SERVER", "1")
        .env("JACK_DEFAULT_SERVER", &name)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(3));
    server.kill().unwrap();
    let _ = server.wait();
    let t0 = Instant::now();
    let output = child.wait_with_output().unwrap();
    assert!(
        t0.elapsed() < Duration::from_secs(10),
        "facecast did not stop after the device vanished"
    );
    let err = String::from_utf8_lossy(&output.stderr);
    assert!(err.contains("stopped:") && err.contains("JACK"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    let recorded = Recording::load(&rec).unwrap();
    assert!(
        recorded.frames().len() >= 30,
        "frames before the loss were kept: {}",
        recorded.frames().len()
    );
    let st: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    assert!(st["stopped_by"].as_str().unwrap().contains("JACK"), "{st}");
}

/// Starts a JACK server (dummy backend) and waits until it answers. The name is fixed, not made
/// per run: a killed server leaves its entry in JACK's shared registry (eight servers at most), and
/// only a server of the same name reclaims it, so per-run names filled the registry after seven runs
/// ("Too many servers already active"). A server that does not come up within 20 s is killed and
/// tried again (the same when it exits at once); after three tries the test fails with jackd's own log.
fn own_jack_server() -> (String, std::process::Child) {
    let name = "facecast_vanish".to_string();
    let mut logs = String::new();
    for attempt in 0..3 {
        let log = std::env::temp_dir().join(format!("{name}.log"));
        let mut server = Command::new("jackd")
            .args(["-n", &name, "--no-realtime", "-d", "dummy"])
            .args(["-r", "44100", "-p", "256"])
            .stdout(std::fs::File::create(&log).unwrap())
            .stderr(std::fs::File::create(log.with_extension("err")).unwrap())
            .spawn()
            .expect("jackd (Debian package jackd2) is needed for this test");
        // Polled so that a jackd which exits at once (its log says why) fails this try at once.
        let t0 = Instant::now();
        let up = loop {
            if server.try_wait().unwrap().is_some() || t0.elapsed() > Duration::from_secs(20) {
                break false;
            }
            let check = Command::new("jack_wait")
                .args(["-s", &name, "-c"])
                .stderr(Stdio::null())
                .output()
                .unwrap();
            if String::from_utf8_lossy(&check.stdout).trim() == "running" {
                break true;
            }
            std::thread::sleep(Duration::from_millis(200));
        };
        if up {
            return (name, server);
        }
        let _ = server.kill();
        let exit = server.wait();
        logs += &format!(
            "try {attempt} ({exit:?}):\n{}{}\n",
            std::fs::read_to_string(&log).unwrap_or_default(),
            std::fs::read_to_string(log.with_extension("err")).unwrap_or_default()
        );
    }
    panic!("the test's JACK server did not start in three tries:\n{logs}");
}
