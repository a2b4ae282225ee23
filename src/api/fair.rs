//! Turns for measurement uploads: at most a few in work at once, the rest
//! waiting, served by urgency and, within one urgency, fairly by flow
//! (start-time fair queueing).
//!
//! # Why
//!
//! Uploads arrive from many cells at once and all end in the one writer
//! ([`crate::db::writer`]). Without a gate every one of them parses its
//! body, competes for the two cores and waits in the writer's lane; a
//! control loop's upload then waits behind every upload that came before
//! it (64 closed-loop clients: ~27 ms each at 2,400 uploads/s). With the
//! gate only [`FairGate::limit`] uploads are in work; the others wait
//! here, parked, their bodies not yet read, and cost nothing.
//!
//! # Order
//!
//! A waiting upload is served by
//! 1. its urgency `u` (0 most urgent … 7, default 3), the `u` parameter of
//!    the HTTP `Priority` header (RFC 9218): a control loop that marks its
//!    requests `Priority: u=1` goes ahead of bulk ingest at the default;
//! 2. then its start tag. Each flow (a session) has a finish tag `F`; a
//!    request of cost `c` (its body's bytes) gets the start tag
//!    `S = max(V, F)` and moves the flow's tag to `F = S + c`, where `V`
//!    is the start tag of the last request let in. Requests are let in by
//!    increasing `S`, so a flow that sends twice as many bytes waits twice
//!    as long between turns, and a flow that was idle starts at `V` (no
//!    credit saved up while idle). This is Goyal, Vin and Cheng's
//!    start-time fair queueing (SIGCOMM 1996);
//! 3. then arrival.
//!
//! # Turns kept for urgent uploads
//!
//! Beyond the `limit`, [`FairGate::with_reserve`] keeps a few turns that
//! only an upload more urgent than the default ([`is_urgent`]: a control
//! loop's) may take. Without them an urgent upload goes first in the line
//! but still waits for one of the `limit` uploads in work to be answered,
//! and those are answered only when the writer's sync that covers them
//! returns: under load, a wait of up to one sync (several milliseconds
//! when the disk is slow) that the same upload on an idle server never
//! has. The other uploads never use these turns: a default upload is let
//! in only while fewer than `limit` are in work.
//!
//! A turn handed to a request whose client went away is passed on to the
//! next; a dropped [`Turn`] (the answer sent, or the request timed out)
//! lets the next one in. No turn is lost: a turn is a value, handed over
//! through the waiter's channel, and whoever drops it lets the next in.

use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap};
use std::sync::{Arc, Mutex, MutexGuard};

use tokio::sync::oneshot;

/// Uploads that may wait for a turn; one more is refused with 503
/// `overloaded` at once.
pub const INGEST_MAX_WAITING: usize = 4096;

/// Urgency when a request says none (RFC 9218 §4.1).
pub const DEFAULT_URGENCY: u8 = 3;
/// Least urgent level.
pub const LOWEST_URGENCY: u8 = 7;

/// Urgency of the uploads of the control listener that say none: more
/// urgent than the default, so they go in the writer's short lane.
pub const CONTROL_URGENCY: u8 = 1;

/// Urgency of a `Priority` header's value (RFC 9218 structured-field
/// dictionary): its `u` member if it is an integer 0–7, else `default`
/// (the RFC asks to ignore what cannot be understood).
pub fn urgency_or(priority: Option<&str>, default: u8) -> u8 {
    priority
        .into_iter()
        .flat_map(|v| v.split(','))
        .filter_map(|member| {
            let (key, value) = member.trim().split_once('=')?;
            (key.trim() == "u").then(|| value.trim().parse::<u8>().ok())?
        })
        .next_back()
        .filter(|u| *u <= LOWEST_URGENCY)
        .unwrap_or(default)
}

/// Turns kept beyond the limit for urgent uploads (see the module doc):
/// a control loop has one upload in work at a time, so a few cover a few
/// cells' control loops at once.
pub const URGENT_RESERVE: usize = 4;

/// Whether an upload of `urgency` is urgent: more urgent than the
/// default, as a control loop's (it then also goes in the writer's short
/// lane).
pub fn is_urgent(urgency: u8) -> bool {
    urgency < DEFAULT_URGENCY
}

/// The gate's answer when its waiting line is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LineFull;

/// At most `limit` holders of a [`Turn`] at once, and `reserve` more
/// urgent ones; see the module doc.
#[derive(Debug)]
pub struct FairGate {
    limit: usize,
    reserve: usize,
    max_waiting: usize,
    state: Mutex<State>,
}

#[derive(Debug, Default)]
struct State {
    /// Turns held (or on their way to a waiter).
    running: usize,
    /// Start tag of the last request let in (`V`).
    virtual_start: u128,
    /// Finish tag of each flow's last request (`F`); flows whose tag is
    /// not beyond `V` are dropped now and then (they start at `V` anyway),
    /// and all of them when the gate is idle.
    finish: HashMap<String, u128>,
    /// The map's size that triggers the next such pruning.
    prune_at: usize,
    waiting: BinaryHeap<Reverse<Waiter>>,
    arrivals: u64,
}

#[derive(Debug)]
struct Waiter {
    urgency: u8,
    start: u128,
    arrival: u64,
    tx: oneshot::Sender<Turn>,
}

impl Waiter {
    fn key(&self) -> (u8, u128, u64) {
        (self.urgency, self.start, self.arrival)
    }
}

impl PartialEq for Waiter {
    fn eq(&self, other: &Self) -> bool {
        self.key() == other.key()
    }
}
impl Eq for Waiter {}
impl PartialOrd for Waiter {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Waiter {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.key().cmp(&other.key())
    }
}

/// The right to be in work; dropping it lets the next waiter in.
#[derive(Debug)]
pub struct Turn {
    gate: Arc<FairGate>,
    /// False for a turn that was handed back after its waiter had gone:
    /// the gate already passed the place on, so dropping it does nothing.
    held: bool,
}

impl Drop for Turn {
    fn drop(&mut self) {
        if self.held {
            self.gate.pass_on();
        }
    }
}

const FIRST_PRUNE: usize = 1024;

impl FairGate {
    /// `limit` (at least 1) turns at once, at most `max_waiting` waiting.
    pub fn new(limit: usize, max_waiting: usize) -> Arc<Self> {
        Self::with_reserve(limit, 0, max_waiting)
    }

    /// As [`FairGate::new`], with `reserve` more turns that only urgent
    /// requests ([`is_urgent`]) may take.
    pub fn with_reserve(limit: usize, reserve: usize, max_waiting: usize) -> Arc<Self> {
        Arc::new(FairGate {
            limit: limit.max(1),
            reserve,
            max_waiting,
            state: Mutex::new(State {
                prune_at: FIRST_PRUNE,
                ..State::default()
            }),
        })
    }

    /// Turns that may be held at once.
    pub fn limit(&self) -> usize {
        self.limit
    }

    /// Requests waiting for a turn now.
    pub fn waiting(&self) -> usize {
        self.lock().waiting.len()
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // The state stays consistent at every unlock; a panic elsewhere
        // while it was held does not make it unusable.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Waits for a turn for a request of flow `flow`, `cost` (bytes, at
    /// least 1) and `urgency` (0–7); [`LineFull`] at once if
    /// `max_waiting` requests already wait.
    pub async fn turn(
        self: &Arc<Self>,
        flow: &str,
        cost: u64,
        urgency: u8,
    ) -> Result<Turn, LineFull> {
        let rx = {
            let mut s = self.lock();
            // A default request gets in while fewer than `limit` are in
            // work and nobody waits; an urgent one also into the reserve,
            // unless a request as urgent already waits.
            let free = if is_urgent(urgency) {
                let ahead = s.waiting.peek().is_some_and(|w| w.0.urgency <= urgency);
                !ahead && s.running < self.limit + self.reserve
            } else {
                s.running < self.limit && s.waiting.is_empty()
            };
            if !free && s.waiting.len() >= self.max_waiting {
                return Err(LineFull);
            }
            let start = s
                .virtual_start
                .max(s.finish.get(flow).copied().unwrap_or(0));
            s.finish
                .insert(flow.to_owned(), start + u128::from(cost.max(1)));
            if free {
                s.running += 1;
                s.virtual_start = start;
                s.prune();
                return Ok(Turn {
                    gate: self.clone(),
                    held: true,
                });
            }
            let (tx, rx) = oneshot::channel();
            s.arrivals += 1;
            let arrival = s.arrivals;
            s.waiting.push(Reverse(Waiter {
                urgency: urgency.min(LOWEST_URGENCY),
                start,
                arrival,
                tx,
            }));
            rx
        };
        // The sender is only dropped with a turn sent or by the gate's own
        // drop, which cannot happen while `self` is alive here.
        rx.await.map_err(|_| LineFull)
    }

    /// A turn was given back: hand it to the first waiter still there, or
    /// free the place.
    fn pass_on(self: &Arc<Self>) {
        let mut s = self.lock();
        // A place of the reserve (more than `limit` in work) goes only to
        // an urgent waiter; the waiters are ordered by urgency first.
        let over = s.running > self.limit;
        while let Some(Reverse(w)) = s.waiting.pop() {
            if over && !is_urgent(w.urgency) {
                s.waiting.push(Reverse(w));
                break;
            }
            s.virtual_start = s.virtual_start.max(w.start);
            let turn = Turn {
                gate: self.clone(),
                held: true,
            };
            match w.tx.send(turn) {
                Ok(()) => {
                    s.prune();
                    return;
                }
                // Its client went away: the place goes to the next.
                Err(mut unused) => unused.held = false,
            }
        }
        s.running -= 1;
        if s.running == 0 {
            // Idle: no flow has anything waiting, so none is owed or owes
            // a turn; the next busy period starts afresh.
            s.finish.clear();
            s.virtual_start = 0;
            s.prune_at = FIRST_PRUNE;
        }
    }
}

impl State {
    /// Drops the flows that no longer have a tag beyond `V` once the map
    /// has doubled since the last pruning (amortised O(1) per request).
    fn prune(&mut self) {
        if self.finish.len() >= self.prune_at {
            let v = self.virtual_start;
            self.finish.retain(|_, f| *f > v);
            self.prune_at = (2 * self.finish.len()).max(FIRST_PRUNE);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn urgency_from_the_priority_header() {
        let urgency_of = |p| urgency_or(p, DEFAULT_URGENCY);
        assert_eq!(urgency_of(None), 3);
        assert_eq!(urgency_of(Some("u=0")), 0);
        assert_eq!(urgency_of(Some("u=1, i")), 1);
        assert_eq!(urgency_of(Some("i, u=6")), 6);
        assert_eq!(urgency_of(Some(" u = 2 ")), 2);
        // Not understood: the default.
        assert_eq!(urgency_of(Some("u=9")), 3);
        assert_eq!(urgency_of(Some("u=-1")), 3);
        assert_eq!(urgency_of(Some("u=high")), 3);
        assert_eq!(urgency_of(Some("")), 3);
        assert_eq!(urgency_of(Some("i")), 3);
    }

    /// Lets `n` requests of (flow, cost, urgency) wait behind one held
    /// turn, then releases it and returns the order in which they got in
    /// (each holds its turn until the next is let in).
    async fn order_of(reqs: &[(&str, u64, u8)]) -> Vec<usize> {
        let gate = FairGate::new(1, 100);
        let first = gate.turn("first", 1, 3).await.unwrap();
        let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel();
        let mut tasks = Vec::new();
        for (k, (flow, cost, u)) in reqs.iter().enumerate() {
            let (g, tx, flow, cost, u) = (gate.clone(), tx.clone(), flow.to_string(), *cost, *u);
            tasks.push(tokio::spawn(async move {
                let turn = g.turn(&flow, cost, u).await.unwrap();
                tx.send(k).unwrap();
                drop(turn);
            }));
            // Each one waiting before the next arrives.
            while gate.waiting() < k + 1 {
                tokio::task::yield_now().await;
            }
        }
        drop(first);
        let mut got = Vec::new();
        for _ in reqs {
            got.push(rx.recv().await.unwrap());
        }
        for t in tasks {
            t.await.unwrap();
        }
        got
    }

    #[test]
    fn flows_not_owed_a_turn_are_pruned_once_the_table_doubles() {
        let mut s = State {
            prune_at: FIRST_PRUNE,
            virtual_start: 1_500,
            ..State::default()
        };
        for k in 1..=1_023u128 {
            s.finish.insert(format!("f{k}"), k * 2);
        }
        s.prune();
        assert_eq!(s.finish.len(), 1_023, "not yet at the size that prunes");
        s.finish.insert("f-last".into(), 2_048);
        s.prune();
        // Tags 1,502..=2,046 (273 of them) and 2,048 are beyond V.
        assert_eq!(s.finish.len(), 274);
        assert!(s.finish.values().all(|f| *f > 1_500));
        assert_eq!(s.prune_at, FIRST_PRUNE);
    }

    #[tokio::test]
    async fn more_urgent_first_then_arrival() {
        let got = order_of(&[("a", 10, 3), ("b", 10, 5), ("c", 10, 1), ("d", 10, 3)]).await;
        assert_eq!(got, vec![2, 0, 3, 1]);
    }

    #[tokio::test]
    async fn flows_take_turns_by_bytes() {
        // Flow a queues three requests, then b one: b's first goes ahead
        // of a's second, and a flow of big requests waits longer.
        let got = order_of(&[("a", 10, 3), ("a", 10, 3), ("a", 10, 3), ("b", 10, 3)]).await;
        assert_eq!(got, vec![0, 3, 1, 2]);
        let got = order_of(&[("big", 100, 3), ("big", 100, 3), ("s", 10, 3), ("s", 10, 3)]).await;
        assert_eq!(got, vec![0, 2, 3, 1]);
    }

    #[tokio::test]
    async fn at_most_limit_at_once_and_a_full_line_is_refused() {
        let gate = FairGate::new(2, 1);
        let a = gate.turn("a", 1, 3).await.unwrap();
        let _b = gate.turn("b", 1, 3).await.unwrap();
        let g = gate.clone();
        let waiter = tokio::spawn(async move { g.turn("c", 1, 3).await.map(|_| ()) });
        while gate.waiting() < 1 {
            tokio::task::yield_now().await;
        }
        assert_eq!(gate.turn("d", 1, 3).await.unwrap_err(), LineFull);
        assert!(!waiter.is_finished());
        drop(a);
        waiter.await.unwrap().unwrap();
        assert_eq!(gate.waiting(), 0);
    }

    #[tokio::test]
    async fn urgent_requests_take_the_reserve_and_the_others_never_do() {
        let gate = FairGate::with_reserve(2, 1, 100);
        let a = gate.turn("a", 1, 3).await.unwrap();
        let b = gate.turn("b", 1, 3).await.unwrap();
        // At the limit: a default request waits.
        let g = gate.clone();
        let waits = tokio::spawn(async move { g.turn("c", 1, 3).await.map(drop) });
        while gate.waiting() < 1 {
            tokio::task::yield_now().await;
        }
        // An urgent one takes the reserve at once, ahead of it.
        let urgent = tokio::time::timeout(Duration::from_secs(5), gate.turn("u", 1, 1))
            .await
            .expect("the reserve is free")
            .unwrap();
        // The reserve is full: the next urgent one waits too.
        let g = gate.clone();
        let urgent2 = tokio::spawn(async move { g.turn("v", 1, 1).await });
        while gate.waiting() < 2 {
            tokio::task::yield_now().await;
        }
        // The reserve's place comes back: it goes to the urgent waiter, not
        // to the default one, which waits for one of the limit's.
        drop(urgent);
        let urgent2 = tokio::time::timeout(Duration::from_secs(5), urgent2)
            .await
            .expect("the reserve's place reaches the urgent waiter")
            .unwrap()
            .unwrap();
        assert_eq!(gate.waiting(), 1, "the default request still waits");
        drop(urgent2);
        tokio::time::sleep(Duration::from_millis(20)).await;
        assert!(
            !waits.is_finished(),
            "a default request never takes the reserve"
        );
        assert_eq!(gate.waiting(), 1);
        drop(a);
        tokio::time::timeout(Duration::from_secs(5), waits)
            .await
            .expect("a place of the limit reaches it")
            .unwrap()
            .unwrap();
        drop(b);
        assert_eq!(gate.lock().running, 0);
    }

    #[tokio::test]
    async fn a_waiter_that_goes_away_loses_no_place() {
        let gate = FairGate::new(1, 10);
        let held = gate.turn("a", 1, 3).await.unwrap();
        // Two waiters; the first gives up before its turn comes.
        let g = gate.clone();
        let gone = tokio::spawn(async move { g.turn("b", 1, 0).await.map(|_| ()) });
        while gate.waiting() < 1 {
            tokio::task::yield_now().await;
        }
        let g = gate.clone();
        let stays = tokio::spawn(async move { g.turn("c", 1, 3).await.map(|_| ()) });
        while gate.waiting() < 2 {
            tokio::task::yield_now().await;
        }
        gone.abort();
        let _ = gone.await;
        drop(held);
        tokio::time::timeout(Duration::from_secs(5), stays)
            .await
            .expect("the turn reaches the waiter that stayed")
            .unwrap()
            .unwrap();
        // And the place is free again.
        let _again = tokio::time::timeout(Duration::from_secs(5), gate.turn("d", 1, 3))
            .await
            .expect("a free place")
            .unwrap();
    }

    #[tokio::test]
    async fn many_flows_all_get_in_and_an_idle_gate_forgets_them() {
        let gate = FairGate::new(4, 100_000);
        let mut tasks = Vec::new();
        for k in 0..5_000u64 {
            let g = gate.clone();
            tasks.push(tokio::spawn(async move {
                let _t = g
                    .turn(&format!("flow-{k}"), 1 + k % 7, (k % 8) as u8)
                    .await
                    .unwrap();
                tokio::task::yield_now().await;
            }));
        }
        for t in tasks {
            t.await.unwrap();
        }
        assert_eq!(gate.waiting(), 0);
        let s = gate.lock();
        assert_eq!(s.running, 0);
        assert!(s.finish.is_empty(), "{}", s.finish.len());
    }
}
