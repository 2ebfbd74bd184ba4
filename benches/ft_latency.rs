//! FT frame-to-handle latency: the time from writing one reading into the transport (the
//! pty master for the serial line, the TCP socket for the URCap) to the driver publishing it
//! on its `watch`. The far end is played by the bench itself (the simulated FT-150's pure
//! state machine answers the handshake), so nothing else sits between the write and the
//! driver: what is measured is the OS transport, the driver's read, decode and publish.
//!
//! Run: `cargo bench --bench ft_latency` (criterion; the median is in
//! `target/criterion/ft_latency_*/new/estimates.json`; criterion's median is that of its
//! samples, each the mean of many iterations).

use std::sync::Arc;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use teslacharge::drivers::ft::codec;
use teslacharge::drivers::ft::serial::{SerialConfig, StopStreamConfig, connect_serial};
use teslacharge::drivers::ft::tcp::{UrcapConfig, connect_urcap};
use teslacharge::drivers::ft::urcap::{self, CommandParser, UrcapCommand, UrcapReply};
use teslacharge::drivers::ft::{DriverConfig, FtHandle};
use teslacharge::simstation::ft150::{Ft150, Ft150Config, Mode, default_identity};
use tokio::io::{AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::net::TcpListener;
use tokio::runtime::Runtime;
use tokio::sync::Mutex;
use tokio::time::Instant;
use tokio_util::sync::CancellationToken;

fn runtime() -> Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime")
}

fn raw_for(i: u64) -> [i16; 6] {
    let k = i16::try_from(i % 10_000).unwrap_or(0);
    [k, -k, k, 1, 2, 3]
}

/// Writes `bytes` for reading `i`, then waits until the driver has published it.
async fn one<W: AsyncWrite + Unpin>(ft: &FtHandle, writer: &Mutex<W>, bytes: &[u8]) -> Duration {
    let mut rx = ft.subscribe();
    let before = rx.borrow_and_update().map_or(0, |r| r.seq);
    let t0 = Instant::now();
    writer.lock().await.write_all(bytes).await.expect("write");
    let _ = tokio::time::timeout(
        Duration::from_secs(2),
        rx.wait_for(|r| r.is_some_and(|r| r.seq > before)),
    )
    .await
    .expect("reading published");
    t0.elapsed()
}

fn serial_pty(c: &mut Criterion) {
    let rt = runtime();
    let (ft, writer) = rt.block_on(async {
        let (master, slave) = tokio_serial::SerialStream::pair().expect("pty");
        let path = tokio_serial::SerialPort::name(&slave).expect("pty name");
        let (mut rd, wr) = tokio::io::split(master);
        let wr = Arc::new(Mutex::new(wr));
        // The handshake side of the simulated sensor; the bench writes the frames.
        let w = Arc::clone(&wr);
        tokio::spawn(async move {
            let _slave = slave;
            let mut dev = Ft150::new(Ft150Config::default());
            let mut buf = [0_u8; 256];
            while let Ok(n) = rd.read(&mut buf).await {
                if n == 0 {
                    break;
                }
                let reply = dev.on_bytes_from_host(buf.get(..n).unwrap_or_default());
                let mut w = w.lock().await;
                let _ = w.write_all(&reply).await;
                if dev.mode() == Mode::Streaming {
                    let _ = w.write_all(&codec::encode_frame(&[0; 6])).await;
                }
            }
        });
        let config = SerialConfig {
            stop: StopStreamConfig {
                quiet: Duration::from_millis(40),
                ..StopStreamConfig::default()
            },
            driver: DriverConfig {
                stale_after: Duration::from_secs(3600),
                ..DriverConfig::default()
            },
            ..SerialConfig::new(path)
        };
        let ft = connect_serial(&config, CancellationToken::new())
            .await
            .expect("connect");
        (ft, wr)
    });
    c.bench_function("ft_latency/serial_pty", |b| {
        b.iter_custom(|iters| {
            rt.block_on(async {
                let mut total = Duration::ZERO;
                for i in 0..iters {
                    total += one(&ft, writer.as_ref(), &codec::encode_frame(&raw_for(i))).await;
                }
                total
            })
        });
    });
}

fn urcap_tcp(c: &mut Criterion) {
    let rt = runtime();
    let (ft, writer) = rt.block_on(async {
        let stream_l = TcpListener::bind("127.0.0.1:0").await.expect("bind");
        let command_l = TcpListener::bind("127.0.0.1:0").await.expect("bind");
        let mut config = UrcapConfig::new(
            stream_l.local_addr().expect("addr"),
            command_l.local_addr().expect("addr"),
        );
        config.driver.stale_after = Duration::from_secs(3600);
        tokio::spawn(async move {
            let identity = default_identity();
            while let Ok((mut s, _)) = command_l.accept().await {
                let mut parser = CommandParser::new();
                let mut buf = [0_u8; 256];
                while let Ok(n) = s.read(&mut buf).await {
                    if n == 0 {
                        break;
                    }
                    for cmd in parser.feed(buf.get(..n).unwrap_or_default()) {
                        let reply = match cmd {
                            UrcapCommand::SetZero => UrcapReply::Zeroed,
                            UrcapCommand::GetSerialNumber => {
                                UrcapReply::SerialNumber(identity.serial_number)
                            }
                            UrcapCommand::GetFirmwareVersion => {
                                UrcapReply::FirmwareVersion(identity.firmware)
                            }
                            UrcapCommand::GetProductionYear => {
                                UrcapReply::ProductionYear(identity.production_year)
                            }
                        };
                        let _ = s.write_all(urcap::format_reply(&reply).as_bytes()).await;
                    }
                }
            }
        });
        let accept = tokio::spawn(async move {
            let (mut s, _) = stream_l.accept().await.expect("accept");
            s.set_nodelay(true).expect("nodelay");
            s.write_all(urcap::format_reading(&[0.0; 6]).as_bytes())
                .await
                .expect("first reading");
            s
        });
        let ft = connect_urcap(&config, CancellationToken::new())
            .await
            .expect("connect");
        let s = accept.await.expect("accepted");
        (ft, Mutex::new(s))
    });
    c.bench_function("ft_latency/urcap_tcp", |b| {
        b.iter_custom(|iters| {
            rt.block_on(async {
                let mut total = Duration::ZERO;
                for i in 0..iters {
                    let text = urcap::format_reading(&codec::counts_to_si(&raw_for(i)));
                    total += one(&ft, &writer, text.as_bytes()).await;
                }
                total
            })
        });
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(50).measurement_time(Duration::from_secs(5));
    targets = serial_pty, urcap_tcp
}
criterion_main!(benches);
