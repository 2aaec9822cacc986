//! Live capture with cpal (ALSA, and JACK for pro-audio setups and machines without a sound card).
//!
//! The device callback only mixes to mono, repairs bad samples and writes into a lock-free SPSC ring
//! ([`rtrb`]); it never allocates, locks, logs or blocks. When the ring is full the samples are
//! dropped and counted, so a stalled engine can never stall the audio device.

use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use cpal::traits::{DeviceTrait, HostTrait, StreamTrait};
use cpal::{FromSample, SizedSample};

use super::ChannelSelect;
pub use crate::source::capture::LiveCounters;
use crate::{Error, Result};

/// One capture device as the user sees it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct InputDevice {
    /// The cpal host it belongs to (`alsa`, `jack`, ...).
    pub host: String,
    /// Stable identifier, e.g. `alsa:default`, `jack:input`.
    pub id: String,
    /// Human-readable name (the id when the device gives none).
    pub name: String,
    /// The device's default input rate, Hz, when it reports one.
    pub default_rate: Option<u32>,
    /// The device's default input channel count, when it reports one.
    pub default_channels: Option<u16>,
    /// Whether it is its host's default input.
    pub is_default: bool,
}

/// Every input device of every compiled-in host that answers.
pub fn list_input_devices() -> Vec<InputDevice> {
    let mut out = Vec::new();
    for host_id in cpal::available_hosts() {
        let Ok(host) = cpal::host_from_id(host_id) else {
            continue;
        };
        let default_id = host
            .default_input_device()
            .and_then(|d| d.id().ok())
            .map(|i| i.to_string());
        let Ok(devices) = host.input_devices() else {
            continue;
        };
        for d in devices {
            let id = d.id().map(|i| i.to_string()).unwrap_or_default();
            let name = d
                .description()
                .map(|x| x.name().to_string())
                .unwrap_or_else(|_| id.clone());
            let cfg = d.default_input_config().ok();
            out.push(InputDevice {
                host: host_id.name().to_string(),
                is_default: default_id.as_deref() == Some(id.as_str()),
                id,
                name,
                default_rate: cfg.as_ref().map(|c| c.sample_rate()),
                default_channels: cfg.as_ref().map(|c| c.channels()),
            });
        }
    }
    out
}

/// What the user asked to capture.
#[derive(Debug, Clone, Default)]
pub struct LiveOptions {
    /// `alsa`, `jack`, ... ; `None` tries the default host.
    pub host: Option<String>,
    /// Matched against the device id (substring) or its name (exact); `None` = default input.
    pub device: Option<String>,
    /// Which input channel to capture, or the mean of all of them.
    pub channels: ChannelSelect,
    /// Requested sample rate; `None` = the device's default.
    pub sample_rate: Option<u32>,
    /// Requested callback size in frames; `None` = the device's default.
    pub buffer_frames: Option<u32>,
    /// Seconds of audio the ring holds before samples are dropped.
    pub ring_seconds: f32,
}

/// A running capture. Dropping it stops the stream.
pub struct LiveInput {
    pub(crate) stream: cpal::Stream,
    pub(crate) consumer: rtrb::Consumer<f32>,
    /// The rate the device delivers, Hz (before resampling).
    pub sample_rate: u32,
    /// Channels the device delivers (mixed or selected to mono in the callback).
    pub device_channels: u16,
    /// The device's id (see [`InputDevice::id`]), for messages.
    pub device: String,
    pub(crate) counters: Arc<LiveCounters>,
    pub(crate) failure: Arc<Mutex<Option<String>>>,
}

impl LiveInput {
    /// The device error that ended the stream, if any (never touched by the callback).
    pub fn failure(&self) -> Option<String> {
        self.failure.lock().ok().and_then(|f| f.clone())
    }
}

fn find_host(name: Option<&str>) -> Result<cpal::Host> {
    match name {
        None => Ok(cpal::default_host()),
        Some(want) => {
            let hosts = cpal::available_hosts();
            let id = hosts
                .iter()
                .find(|h| h.name().eq_ignore_ascii_case(want))
                .ok_or_else(|| {
                    let names: Vec<_> = hosts.iter().map(|h| h.name()).collect();
                    Error::InvalidInput(format!(
                        "audio host `{want}` is not available; compiled-in hosts: {}",
                        names.join(", ")
                    ))
                })?;
            cpal::host_from_id(*id)
                .map_err(|e| Error::InvalidInput(format!("audio host `{want}`: {e}")))
        }
    }
}

/// Opens the capture device and starts streaming into the ring.
pub fn open(opts: &LiveOptions) -> Result<LiveInput> {
    let host = find_host(opts.host.as_deref())?;
    let device = match &opts.device {
        None => host.default_input_device().ok_or_else(|| {
            Error::InvalidInput(
                "there is no default input device; list them with `facecast devices`".into(),
            )
        })?,
        Some(want) => {
            let devices = host
                .input_devices()
                .map_err(|e| Error::InvalidInput(format!("listing input devices: {e}")))?;
            devices
                .into_iter()
                .find(|d| {
                    d.description().map(|x| x.name() == want).unwrap_or(false)
                        || d.id()
                            .map(|i| i.to_string().contains(want.as_str()))
                            .unwrap_or(false)
                })
                .ok_or_else(|| {
                    Error::InvalidInput(format!(
                        "no input device matches `{want}`; list them with `facecast devices`"
                    ))
                })?
        }
    };
    let label = device
        .id()
        .map(|i| i.to_string())
        .unwrap_or_else(|_| "unknown device".into());
    let default = device
        .default_input_config()
        .map_err(|e| Error::InvalidInput(format!("{label}: no usable input configuration: {e}")))?;
    let mut config = default.config();
    if let Some(r) = opts.sample_rate {
        config.sample_rate = r;
    }
    if let Some(b) = opts.buffer_frames {
        config.buffer_size = cpal::BufferSize::Fixed(b);
    }
    let channels = config.channels as usize;
    if channels == 0 {
        return Err(Error::InvalidInput(format!(
            "{label} reports 0 input channels"
        )));
    }
    if let ChannelSelect::Channel(c) = opts.channels {
        if c >= channels {
            return Err(Error::InvalidInput(format!(
                "{label} has {channels} input channel(s); channel {c} does not exist"
            )));
        }
    }
    let rate = config.sample_rate;
    let ring_len = ((rate as f32 * opts.ring_seconds.max(0.5)) as usize).max(4096);
    let (producer, consumer) = rtrb::RingBuffer::<f32>::new(ring_len);
    let counters = Arc::new(LiveCounters::default());
    let failure = Arc::new(Mutex::new(None));

    let err_counters = counters.clone();
    let err_failure = failure.clone();
    let err_label = label.clone();
    // Runs on cpal's error path, not the audio callback: locking here is fine.
    let on_error = move |e: cpal::Error| {
        let gone = matches!(
            e.kind(),
            cpal::ErrorKind::DeviceNotAvailable | cpal::ErrorKind::HostUnavailable
        );
        if gone {
            if let Ok(mut f) = err_failure.lock() {
                *f = Some(format!("{err_label} stopped: {e}"));
            }
            err_counters.lost.store(true, Ordering::Release);
        }
    };

    let select = opts.channels;
    let timeout = Some(Duration::from_secs(3));
    // One monomorphised callback per sample format the device may deliver.
    macro_rules! open_as {
        ($t:ty) => {
            build::<$t>(
                &device,
                config,
                channels,
                select,
                producer,
                counters.clone(),
                on_error,
                timeout,
            )
        };
    }
    let stream = match default.sample_format() {
        cpal::SampleFormat::F32 => open_as!(f32),
        cpal::SampleFormat::I16 => open_as!(i16),
        cpal::SampleFormat::I32 => open_as!(i32),
        cpal::SampleFormat::U16 => open_as!(u16),
        cpal::SampleFormat::U8 => open_as!(u8),
        cpal::SampleFormat::F64 => open_as!(f64),
        other => {
            return Err(Error::InvalidInput(format!(
                "{label} delivers {other:?} samples, which facecast does not read"
            )))
        }
    }
    .map_err(|e| Error::InvalidInput(format!("{label}: cannot open the input stream: {e}")))?;
    stream
        .play()
        .map_err(|e| Error::InvalidInput(format!("{label}: cannot start capture: {e}")))?;
    Ok(LiveInput {
        stream,
        consumer,
        sample_rate: rate,
        device_channels: channels as u16,
        device: label,
        counters,
        failure,
    })
}

#[allow(clippy::too_many_arguments)]
fn build<T>(
    device: &cpal::Device,
    config: cpal::StreamConfig,
    channels: usize,
    select: ChannelSelect,
    mut producer: rtrb::Producer<f32>,
    counters: Arc<LiveCounters>,
    on_error: impl FnMut(cpal::Error) + Send + 'static,
    timeout: Option<Duration>,
) -> std::result::Result<cpal::Stream, cpal::Error>
where
    T: SizedSample + Send + 'static,
    f32: FromSample<T>,
{
    device.build_input_stream::<T, _, _>(
        config,
        move |data: &[T], _| push_block(data, channels, select, &mut producer, &counters),
        on_error,
        timeout,
    )
}

/// The audio callback's whole job: [`crate::source::capture::push_block`] with cpal's sample conversion.
/// Public for the real-time safety test.
pub fn push_block<T>(
    data: &[T],
    channels: usize,
    select: ChannelSelect,
    producer: &mut rtrb::Producer<f32>,
    counters: &LiveCounters,
) where
    T: SizedSample,
    f32: FromSample<T>,
{
    crate::source::capture::push_block(data, channels, select, producer, counters, |s| {
        s.to_sample::<f32>()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn push_block_mixes_repairs_and_drops_when_full() {
        let (mut p, mut c) = rtrb::RingBuffer::<f32>::new(4);
        let counters = LiveCounters::default();
        let stereo = [0.5f32, 0.1, f32::NAN, 0.2, 2.0, 2.0];
        push_block(&stereo, 2, ChannelSelect::Downmix, &mut p, &counters);
        let got: Vec<f32> = std::iter::from_fn(|| c.pop().ok()).collect();
        assert_eq!(got, vec![0.3, 0.0, 1.0]);
        assert_eq!(counters.non_finite.load(Ordering::Relaxed), 1);
        assert_eq!(counters.clipped.load(Ordering::Relaxed), 1);
        // A full ring drops the rest and counts it; the callback returns at once.
        let block = [0.25f32; 6];
        push_block(&block, 1, ChannelSelect::Downmix, &mut p, &counters);
        assert_eq!(counters.dropped.load(Ordering::Relaxed), 2);
        assert_eq!(counters.frames.load(Ordering::Relaxed), 9);
    }

    #[test]
    fn integer_samples_are_scaled() {
        let (mut p, mut c) = rtrb::RingBuffer::<f32>::new(8);
        let counters = LiveCounters::default();
        push_block(
            &[i16::MIN, 0, 16384],
            1,
            ChannelSelect::Channel(0),
            &mut p,
            &counters,
        );
        let got: Vec<f32> = std::iter::from_fn(|| c.pop().ok()).collect();
        assert_eq!(got, vec![-1.0, 0.0, 0.5]);
    }

    #[test]
    fn unknown_host_is_a_clear_error() {
        let err = open(&LiveOptions {
            host: Some("nosuchhost".into()),
            ..Default::default()
        })
        .err()
        .unwrap()
        .to_string();
        assert!(err.contains("nosuchhost"), "{err}");
    }
}
