//! The reference key map and the action scaling, written once for every place a person drives
//! (the simulator's keyboard play, dream play) and every model that reads actions (the reward
//! models, MPC). From the original's keyboard recording (`user_extract.py`) and §4 of the
//! paper's code (*Learning Safe Agent Behaviour from Human Preferences and Justifications via
//! World Models*): one persistent action; Left/Right set steer −1/+1, Up sets gas 1.0, Down
//! sets brake 0.8; releasing Left/Right resets steer only if it still holds that key's value;
//! releasing Up/Down resets gas/brake to 0. Several keys may be held at once.
//!
//! [`scale_action`] maps an action to [−1, 1] with 2(a − low)/(high − low) − 1 over the action
//! space low = (−1, 0, 0), high = (1, 1, 1): steer stays, gas {0, 1} → {−1, 1}, brake
//! {0, 0.8} → {−1, 0.6}; the preference models read the scaled copy.

use dropj_protocol::msg::CarAction;

/// An arrow key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    /// Steer left (−1).
    Left,
    /// Steer right (+1).
    Right,
    /// Gas 1.0.
    Up,
    /// Brake 0.8.
    Down,
}

impl Key {
    /// From a browser `KeyboardEvent.key` name (`ArrowLeft`, or the old `Left`, …); other
    /// names are `None`.
    pub fn from_browser(name: &str) -> Option<Key> {
        match name {
            "ArrowLeft" | "Left" => Some(Key::Left),
            "ArrowRight" | "Right" => Some(Key::Right),
            "ArrowUp" | "Up" => Some(Key::Up),
            "ArrowDown" | "Down" => Some(Key::Down),
            _ => None,
        }
    }
}

/// The persistent keyboard action.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Keyboard {
    /// The current action.
    pub action: CarAction,
}

impl Keyboard {
    /// A key went down.
    pub fn press(&mut self, k: Key) {
        match k {
            Key::Left => self.action.steer = -1.0,
            Key::Right => self.action.steer = 1.0,
            Key::Up => self.action.gas = 1.0,
            Key::Down => self.action.brake = 0.8,
        }
    }

    /// A key went up.
    pub fn release(&mut self, k: Key) {
        match k {
            Key::Left if self.action.steer == -1.0 => self.action.steer = 0.0,
            Key::Right if self.action.steer == 1.0 => self.action.steer = 0.0,
            Key::Up => self.action.gas = 0.0,
            Key::Down => self.action.brake = 0.0,
            _ => {}
        }
    }
}

/// The action scaled to [−1, 1] per dimension (see the module doc).
pub fn scale_action(a: &CarAction) -> CarAction {
    let scale = |x: f32, lo: f32, hi: f32| 2.0 * (x - lo) / (hi - lo) - 1.0;
    CarAction {
        steer: scale(a.steer, -1.0, 1.0),
        gas: scale(a.gas, 0.0, 1.0),
        brake: scale(a.brake, 0.0, 1.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn release_rules_of_the_original() {
        let mut kb = Keyboard::default();
        kb.press(Key::Left);
        kb.press(Key::Right);
        assert_eq!(kb.action.steer, 1.0);
        kb.release(Key::Left);
        assert_eq!(kb.action.steer, 1.0, "releasing Left keeps Right's steer");
        kb.release(Key::Right);
        assert_eq!(kb.action.steer, 0.0);
        kb.press(Key::Up);
        kb.press(Key::Down);
        assert_eq!((kb.action.gas, kb.action.brake), (1.0, 0.8));
        kb.release(Key::Up);
        kb.release(Key::Down);
        assert_eq!(kb.action, CarAction::default());
        assert_eq!(Key::from_browser("Space"), None);
    }

    #[test]
    fn scaling_matches_the_reference_table() {
        let s = scale_action(&CarAction {
            steer: -1.0,
            gas: 1.0,
            brake: 0.8,
        });
        assert_eq!(s.steer, -1.0);
        assert_eq!(s.gas, 1.0);
        assert!((s.brake - 0.6).abs() < 1e-6);
        let z = scale_action(&CarAction::default());
        assert_eq!((z.steer, z.gas, z.brake), (0.0, -1.0, -1.0));
    }
}
