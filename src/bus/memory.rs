//! An in-memory bus: every frame sent by one endpoint is delivered to every
//! other endpoint, as on a real CAN bus with no errors. For tests.

use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};

use super::{Frame, FrameSink};

type Subscribers = Arc<Mutex<Vec<(usize, Sender<Frame>)>>>;

/// The bus; clone endpoints from it.
#[derive(Clone, Default)]
pub struct MemoryBus {
    subscribers: Subscribers,
    next: Arc<Mutex<usize>>,
}

/// One node's connection.
pub struct Endpoint {
    id: usize,
    bus: MemoryBus,
    rx: Receiver<Frame>,
}

impl MemoryBus {
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// A new endpoint that receives every frame the others send.
    #[must_use]
    pub fn endpoint(&self) -> Endpoint {
        let (tx, rx) = channel();
        let mut next = self
            .next
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let id = *next;
        *next += 1;
        self.subscribers
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .push((id, tx));
        Endpoint {
            id,
            bus: self.clone(),
            rx,
        }
    }
}

impl Endpoint {
    /// Frames received so far, without waiting.
    #[must_use]
    pub fn drain(&self) -> Vec<Frame> {
        self.rx.try_iter().collect()
    }
}

impl FrameSink for Endpoint {
    fn send(&mut self, frame: &Frame) -> std::io::Result<()> {
        let subs = self
            .bus
            .subscribers
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        for (id, tx) in subs.iter() {
            if *id != self.id {
                // A closed endpoint is a node that left the bus: not an error.
                let _ = tx.send(frame.clone());
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dbc::FrameId;

    #[test]
    fn frames_reach_the_others_not_the_sender() {
        let bus = MemoryBus::new();
        let mut a = bus.endpoint();
        let b = bus.endpoint();
        let c = bus.endpoint();
        let f = Frame {
            id: FrameId::standard(0x123),
            data: vec![1, 2],
            fd: false,
        };
        a.send(&f).expect("send");
        assert_eq!(b.drain(), vec![f.clone()]);
        assert_eq!(c.drain(), vec![f]);
        assert!(a.drain().is_empty());
    }
}
