//! A host's relays: the world's frames onto its own shared memory, its agents' uplinks up to
//! the world's host.

use super::*;

/// A host, downstream: publishes the world's frames on this host's shared memory and rings its bell.
pub(super) fn host_down(
    relay: &Relay,
    name: &str,
    near_words: usize,
    heard: &Mutex<Instant>,
    done: &AtomicBool,
    stop: &AtomicBool,
) -> Result<(), BridgeError> {
    let (session, run, n) = (&relay.session, &relay.run, relay.n);
    let node = run.quiet_node("bridge-down", true)?;
    let services = Services::open(&node, run, n)?;
    let subscriber = session
        .declare_subscriber(keys::down(run.as_str(), name))
        .wait()
        .map_err(zerr("declaring the downlink subscriber"))?;
    // Sized as the world sizes its own, and made before any agent starts, as on its host.
    let ports = services.world_ports(n, 2 * near_words)?;
    let bell = Bell::open_or_create(run)?;
    let _ = relay.ready.send(());
    while !stop.load(Ordering::SeqCst) {
        let sample = match subscriber.recv_timeout(Duration::from_millis(100)) {
            Ok(Some(s)) => s,
            Ok(None) => continue,
            Err(_) => break,
        };
        *heard.lock().unwrap_or_else(|e| e.into_inner()) = Instant::now();
        tracing::debug!(bytes = sample.payload().len(), "frame received");
        let Some(frame) = decode::<Downlink>(&sample.payload().to_bytes()) else {
            tracing::warn!(run = %run, "a frame from the world's host does not decode");
            continue;
        };
        if frame.is_empty() {
            continue;
        }
        for (h, batch) in &frame.alpha {
            let mut s = ports
                .alpha
                .loan_slice_uninit(batch.len())
                .map_err(ipc("loaning α relay"))?;
            *s.user_header_mut() = *h;
            s.write_from_slice(batch)
                .send()
                .map_err(ipc("sending α relay"))?;
        }
        let mut last = false;
        for (h, entries) in &frame.state {
            let mut s = ports
                .state
                .loan_slice_uninit(entries.len())
                .map_err(ipc("loaning snapshot"))?;
            *s.user_header_mut() = *h;
            s.write_from_slice(entries)
                .send()
                .map_err(ipc("sending snapshot"))?;
            last |= h.done();
        }
        bell.ring();
        ports
            .notifier
            .notify()
            .map_err(ipc("notifying listeners"))?;
        if last {
            done.store(true, Ordering::SeqCst);
        }
    }
    Ok(())
}

/// A host, upstream: relays its agents' uplinks to the world's host.
pub(super) fn host_up(
    relay: &Relay,
    name: &str,
    host: u32,
    robots: &[u32],
    stop: &AtomicBool,
) -> Result<(), BridgeError> {
    let (session, run, n) = (&relay.session, &relay.run, relay.n);
    let node = run.quiet_node("bridge-up", false)?;
    let services = Services::open(&node, run, n)?;
    let groups: BTreeSet<usize> = robots
        .iter()
        .map(|&r| shm::input_group(r as usize))
        .collect();
    let mut subs = Vec::new();
    for &g in &groups {
        let service = services.input[g]
            .as_ref()
            .expect("open() opens every group");
        subs.push(
            service
                .subscriber_builder()
                .create()
                .map_err(ipc("bridge input subscriber"))?,
        );
    }
    let bell = Bell::open_or_create(run)?;
    let publisher = session
        .declare_publisher(keys::up(run.as_str(), name))
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .map_err(zerr("declaring the uplink publisher"))?;
    let _ = relay.ready.send(());
    let mine: HashSet<u32> = robots.iter().copied().collect();
    let mut batch = UplinkBatch::default();
    // This bridge is its host's collector: it sleeps until an agent's uplink is in.
    let mut seen = bell.arrivals();
    while !stop.load(Ordering::SeqCst) {
        bell.wait_arrivals(seen, 1, NAP);
        seen = bell.arrivals();
        batch.uplinks.clear();
        for s in &subs {
            while let Some(u) = s.receive().map_err(ipc("bridge receiving inputs"))? {
                let mut u = *u.payload();
                // Only this host's robots, and never a "gone": that is the world host's word.
                if mine.contains(&u.robot) && u.kind != Uplink::GONE {
                    u.host = host;
                    batch.uplinks.push(u);
                }
            }
        }
        if !batch.uplinks.is_empty() {
            publisher
                .put(encode(&batch))
                .wait()
                .map_err(zerr("sending uplinks"))?;
        }
    }
    Ok(())
}
