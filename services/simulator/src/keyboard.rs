//! Arrow keys → action, exactly as the original's keyboard recording (`user_extract.py`): one
//! persistent action; Left/Right set steer −1/+1, Up sets gas 1.0, Down sets brake 0.8;
//! releasing Left/Right resets steer only if it still holds that key's value; releasing Up/Down
//! resets gas/brake to 0. Several keys may be held at once.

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
    /// From a browser `KeyboardEvent.key` name (`ArrowLeft`, …).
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
        assert_eq!(
            kb.action.steer, 1.0,
            "releasing Left keeps a steer set by Right"
        );
        kb.release(Key::Right);
        assert_eq!(kb.action.steer, 0.0);
        kb.press(Key::Up);
        kb.press(Key::Down);
        assert_eq!((kb.action.gas, kb.action.brake), (1.0, 0.8));
        kb.release(Key::Up);
        assert_eq!((kb.action.gas, kb.action.brake), (0.0, 0.8));
        assert_eq!(Key::from_browser("ArrowDown"), Some(Key::Down));
        assert_eq!(Key::from_browser("a"), None);
    }
}
