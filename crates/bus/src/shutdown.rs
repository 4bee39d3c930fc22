//! Telling a service to stop, mini-redis style: a service's `run` takes a
//! [`Shutdown`] and finishes its work (last health message, flushed files)
//! when it fires. `main` passes [`Shutdown::ctrl_c`]; tests pass one made
//! with [`Shutdown::new`] and fire it through the [`ShutdownTrigger`].

use std::future::{Future, IntoFuture};
use std::pin::Pin;
use tokio::sync::watch;

/// A signal to stop. Clone it for every task that must stop; each clone
/// fires at the same moment.
#[derive(Clone, Debug)]
pub struct Shutdown {
    rx: watch::Receiver<bool>,
}

/// Fires every [`Shutdown`] made with it. Dropping it fires them too, so a
/// test that panics never leaves a service running.
#[derive(Debug)]
pub struct ShutdownTrigger {
    tx: watch::Sender<bool>,
}

impl ShutdownTrigger {
    /// Fires the signal.
    pub fn trigger(&self) {
        self.tx.send_replace(true);
    }

    /// Another signal fired by this trigger.
    pub fn subscribe(&self) -> Shutdown {
        Shutdown {
            rx: self.tx.subscribe(),
        }
    }
}

impl Drop for ShutdownTrigger {
    fn drop(&mut self) {
        self.tx.send_replace(true);
    }
}

impl Shutdown {
    /// A signal and the trigger that fires it.
    pub fn new() -> (ShutdownTrigger, Shutdown) {
        let (tx, rx) = watch::channel(false);
        (ShutdownTrigger { tx }, Shutdown { rx })
    }

    /// A signal that fires on ctrl-c (SIGINT) or SIGTERM, the way `docker
    /// stop` and systemd ask a process to end. Needs a tokio runtime.
    pub fn ctrl_c() -> Shutdown {
        let (trigger, shutdown) = Shutdown::new();
        tokio::spawn(async move {
            wait_for_signal().await;
            tracing::info!("shutdown requested");
            trigger.trigger();
        });
        shutdown
    }

    /// A signal that never fires (for one-shot runs that end by themselves).
    pub fn never() -> Shutdown {
        let (trigger, shutdown) = Shutdown::new();
        // Keeping the sender alive forever is the point: nothing fires it.
        std::mem::forget(trigger);
        shutdown
    }

    /// Whether the signal has fired.
    pub fn is_shutdown(&self) -> bool {
        *self.rx.borrow()
    }

    /// Waits until the signal fires; returns at once if it has.
    pub async fn wait(&mut self) {
        // An error means every sender is gone; a dropped trigger sets `true`
        // first, so treating it as "fired" is right either way.
        let _ = self.rx.wait_for(|fired| *fired).await;
    }
}

impl IntoFuture for Shutdown {
    type Output = ();
    type IntoFuture = Pin<Box<dyn Future<Output = ()> + Send>>;
    fn into_future(mut self) -> Self::IntoFuture {
        Box::pin(async move { self.wait().await })
    }
}

#[cfg(unix)]
async fn wait_for_signal() {
    use tokio::signal::unix::{signal, SignalKind};
    match signal(SignalKind::terminate()) {
        Ok(mut term) => {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
        }
        Err(e) => {
            tracing::warn!(error = %e, "cannot listen for SIGTERM; ctrl-c only");
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}

#[cfg(not(unix))]
async fn wait_for_signal() {
    let _ = tokio::signal::ctrl_c().await;
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[tokio::test]
    async fn trigger_fires_every_clone() {
        let (trigger, a) = Shutdown::new();
        let mut b = a.clone();
        assert!(!a.is_shutdown());
        trigger.trigger();
        tokio::time::timeout(Duration::from_secs(5), b.wait())
            .await
            .expect("clone fired");
        tokio::time::timeout(Duration::from_secs(5), a.into_future())
            .await
            .expect("original fired");
    }

    #[tokio::test]
    async fn dropping_the_trigger_fires() {
        let (trigger, mut s) = Shutdown::new();
        drop(trigger);
        tokio::time::timeout(Duration::from_secs(5), s.wait())
            .await
            .expect("fired on drop");
    }
}
