//! `terraspec watch`: a live terminal view of the map.
//!
//! Each map block is two characters: the class glyph (coloured with the class palette) and
//! the friction in tenths (`A7` = class A, friction 0.7–0.8), on a background whose
//! brightness follows friction. `@` and an arrow mark the robot and its heading. The map is
//! downsampled so that the status line, the map and the legend fit the terminal.

use std::io::{self, IsTerminal, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use crossterm::style::{Color, Print, ResetColor, SetBackgroundColor, SetForegroundColor};
use crossterm::{cursor, execute, queue, terminal};
use terraspec_ipc::map::NO_CLASS;
use terraspec_ipc::stats::{Stage, StatsSample};

use crate::cli::{GlobalArgs, WatchArgs};
use crate::connect::{Connection, MapFeed};
use crate::palette::{self, Rgb};
use terraspec_eval::MapCopy;

/// Longest wait for a map event before keys are checked again: keeps `q` prompt.
const EVENT_WAIT: Duration = Duration::from_millis(100);
/// Terminal size assumed when it cannot be read (the classic VT100).
const FALLBACK_SIZE: (u16, u16) = (80, 24);
/// How long `--once` waits for stats: the daemon reports once a second, and a new
/// subscriber receives the latest report with the next one.
const STATS_WAIT: Duration = Duration::from_millis(1200);
/// Lines that are not map: status and legend.
const CHROME_LINES: usize = 2;

/// One character cell of the screen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Glyph {
    /// The character.
    pub ch: char,
    /// Foreground colour, `None` for the terminal's default.
    pub fg: Option<Rgb>,
    /// Background colour, `None` for the terminal's default.
    pub bg: Option<Rgb>,
}

impl Glyph {
    fn plain(ch: char) -> Self {
        Glyph { ch, fg: None, bg: None }
    }
}

/// A composed screen: `rows` lines of exactly `cols` glyphs.
#[derive(Debug, Clone, PartialEq)]
pub struct Screen {
    /// The lines, top first.
    pub lines: Vec<Vec<Glyph>>,
}

impl Screen {
    /// The screen as plain text, one line per row, trailing spaces trimmed.
    pub fn to_plain(&self) -> String {
        self.lines.iter().map(|l| l.iter().map(|g| g.ch).collect::<String>().trim_end().to_string() + "\n").collect()
    }

    /// Writes the screen at the top-left corner, in 256 colours (which every terminal
    /// emulator in use supports, unlike 24-bit colour).
    pub fn paint(&self, out: &mut impl Write) -> io::Result<()> {
        for (row, line) in self.lines.iter().enumerate() {
            queue!(out, cursor::MoveTo(0, row as u16))?;
            for g in line {
                queue!(out, SetForegroundColor(ansi(g.fg)), SetBackgroundColor(ansi(g.bg)), Print(g.ch))?;
            }
        }
        queue!(out, ResetColor)?;
        out.flush()
    }
}

/// Nearest entry of the xterm 6×6×6 colour cube.
fn ansi(colour: Option<Rgb>) -> Color {
    let level = |v: u8| (u16::from(v) * 5 + 127) / 255;
    colour.map_or(Color::Reset, |(r, g, b)| Color::AnsiValue((16 + 36 * level(r) + 6 * level(g) + level(b)) as u8))
}

/// Composes the view of `map` (and `stats`) for a `cols × rows` terminal.
pub fn compose(map: &MapCopy, stats: Option<&StatsSample>, cols: u16, rows: u16) -> Screen {
    let (cols, rows) = (usize::from(cols.max(1)), usize::from(rows.max(1)));
    let mut lines = vec![text_line(&status_text(map, stats), cols)];
    let grid_rows = rows.saturating_sub(CHROME_LINES);
    if grid_rows > 0 {
        lines.extend(map_lines(map, cols, grid_rows));
    }
    if rows >= CHROME_LINES {
        lines.push(text_line(&legend_text(map), cols));
    }
    lines.truncate(rows);
    Screen { lines }
}

/// `text` cut or padded to `cols` glyphs.
fn text_line(text: &str, cols: usize) -> Vec<Glyph> {
    text.chars().chain(std::iter::repeat(' ')).take(cols).map(Glyph::plain).collect()
}

fn status_text(map: &MapCopy, stats: Option<&StatsSample>) -> String {
    let h = &map.header;
    let mut s = format!(
        "#{} @({:.1},{:.1}) {:.0}°",
        h.sequence,
        h.robot_x,
        h.robot_y,
        h.robot_yaw.to_degrees().rem_euclid(360.0)
    );
    match stats {
        Some(st) => {
            let inf = &st.stages[Stage::Inference as usize];
            // Rejections only when there are some: 80 columns are tight.
            let rejected = match st.rejected_total() {
                0 => String::new(),
                n => format!(" rej {n}"),
            };
            s += &format!(
                " | frames {}{rejected} | cells {}/{} | inf p50/p99 {:.1}/{:.1} ms",
                st.frames_processed,
                st.cells_observed,
                st.cells_total,
                inf.p50_us * 1e-3,
                inf.p99_us * 1e-3
            );
        }
        None => s += &format!(" | cells {}/{} | no stats yet", map.observed_count(), map.cells.len()),
    }
    if let Some(shares) = condition_shares(map) {
        s += &format!(" | {shares}");
    }
    s
}

/// The share of observed cells in each surface condition (argmax), e.g. "dry 70% wet 30%";
/// `None` while the model has no condition head or no cell has a condition yet.
fn condition_shares(map: &MapCopy) -> Option<String> {
    let h = &map.header;
    let m = (h.condition_count as usize).min(terraspec_ipc::MAX_CONDITIONS);
    let mut counts = [0usize; terraspec_ipc::MAX_CONDITIONS];
    for c in map.cells.iter().filter(|c| c.is_observed() && usize::from(c.condition_id) < m) {
        counts[usize::from(c.condition_id)] += 1;
    }
    let total: usize = counts.iter().sum();
    (total > 0).then(|| {
        (0..m)
            .map(|i| format!("{} {:.0}%", h.condition_name(i), 100.0 * counts[i] as f64 / total as f64))
            .collect::<Vec<_>>()
            .join(" ")
    })
}

/// "q quits" first, so that a narrow terminal cuts the class list rather than the way out.
fn legend_text(map: &MapCopy) -> String {
    let names = map.class_names();
    let glyphs = palette::class_glyphs(&names);
    let classes: Vec<String> = glyphs.iter().zip(&names).map(|(g, n)| format!("{g} {n}")).collect();
    format!("q quits | {} | 0-9 friction | @ robot", classes.join(" "))
}

/// The map, downsampled by a whole factor so that two characters show one square block.
fn map_lines(map: &MapCopy, cols: usize, grid_rows: usize) -> Vec<Vec<Glyph>> {
    let (w, h) = (map.header.width as usize, map.header.height as usize);
    let block = w.div_ceil((cols / 2).max(1)).max(h.div_ceil(grid_rows)).max(1);
    let (bw, bh) = (w.div_ceil(block), h.div_ceil(block));
    let glyphs = palette::class_glyphs(&map.class_names());
    let robot = map
        .header
        .cell_index(map.header.robot_x, map.header.robot_y)
        .map(|i| (i % w.max(1) / block, i / w.max(1) / block));
    let mut lines: Vec<Vec<Glyph>> = (0..bh)
        .map(|line| {
            // The top line shows the largest y.
            let by = bh - 1 - line;
            let mut glyph_line: Vec<Glyph> = (0..bw)
                .flat_map(|bx| match robot == Some((bx, by)) {
                    true => robot_glyphs(map.header.robot_yaw),
                    false => block_glyphs(map, &glyphs, bx * block, by * block, block),
                })
                .collect();
            glyph_line.resize(cols, Glyph::plain(' '));
            glyph_line.truncate(cols);
            glyph_line
        })
        .collect();
    lines.resize(grid_rows, vec![Glyph::plain(' '); cols]);
    lines
}

/// The robot and an arrow for its heading.
fn robot_glyphs(yaw: f64) -> [Glyph; 2] {
    const ARROWS: [char; 8] = ['>', '/', '^', '\\', '<', '/', 'v', '\\'];
    let octant = (yaw.rem_euclid(std::f64::consts::TAU) / std::f64::consts::FRAC_PI_4).round() as usize % 8;
    let style = |ch| Glyph { ch, fg: Some((0, 0, 0)), bg: Some((0xFF, 0xFF, 0xFF)) };
    [style('@'), style(ARROWS[octant])]
}

/// The two glyphs of the block whose lower-left cell is (`col0`, `row0`): majority class
/// and mean friction over its observed cells.
fn block_glyphs(map: &MapCopy, glyphs: &[char], col0: usize, row0: usize, block: usize) -> [Glyph; 2] {
    let (w, h) = (map.header.width as usize, map.header.height as usize);
    let mut votes = [0usize; terraspec_ipc::MAX_CLASSES + 1];
    let (mut friction, mut observed) = (0f32, 0usize);
    for row in row0..(row0 + block).min(h) {
        for cell in &map.cells[row * w + col0..row * w + (col0 + block).min(w)] {
            if cell.is_observed() {
                observed += 1;
                friction += cell.friction_mean;
                let slot = if cell.class_id == NO_CLASS { votes.len() - 1 } else { usize::from(cell.class_id) };
                votes[slot.min(votes.len() - 1)] += 1;
            }
        }
    }
    if observed == 0 {
        let dot = Glyph { ch: '.', fg: Some(palette::UNOBSERVED), bg: None };
        return [dot, dot];
    }
    let friction = friction / observed as f32;
    let winner = (0..votes.len()).max_by_key(|&k| (votes[k], std::cmp::Reverse(k))).unwrap_or(0);
    let (ch, fg) = match glyphs.get(winner) {
        Some(&g) => (g, palette::class_colour(winner)),
        None => ('?', palette::NO_CLASS),
    };
    let shade = (24.0 + 72.0 * friction.clamp(0.0, 1.0)) as u8;
    let bg = Some((shade, shade, shade));
    let digit = char::from_digit((friction.clamp(0.0, 0.99) * 10.0) as u32, 10).unwrap_or('?');
    [Glyph { ch, fg: Some(fg), bg }, Glyph { ch: digit, fg: Some((0xEE, 0xEE, 0xEE)), bg }]
}

/// Runs `watch`.
pub fn run(global: &GlobalArgs, args: &WatchArgs) -> Result<()> {
    let conn = super::connect(global)?;
    let mut feed = conn.map_feed()?;
    let map = feed.wait_first(conn.timeout())?;
    if args.once {
        let (cols, rows) = terminal_size();
        let stats = conn.stats_within(STATS_WAIT.min(conn.timeout()))?;
        let screen = compose(&map, stats.as_ref(), args.cols.unwrap_or(cols), args.rows.unwrap_or(rows));
        print!("{}", screen.to_plain());
        return Ok(());
    }
    live(&conn, &mut feed, map)
}

/// The terminal's size, or 80×24 when stdout is not a terminal.
fn terminal_size() -> (u16, u16) {
    match io::stdout().is_terminal() {
        true => terminal::size().unwrap_or(FALLBACK_SIZE),
        false => FALLBACK_SIZE,
    }
}

/// Raw mode and the alternate screen, restored on drop (normal exit, error or panic).
pub struct TerminalGuard;

impl TerminalGuard {
    /// Enters raw mode and the alternate screen.
    pub fn enter() -> Result<Self> {
        let default_hook = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            restore_terminal();
            default_hook(info);
        }));
        terminal::enable_raw_mode().context("cannot put the terminal in raw mode")?;
        execute!(io::stdout(), terminal::EnterAlternateScreen, cursor::Hide)
            .context("cannot enter the alternate screen")?;
        Ok(TerminalGuard)
    }
}

impl Drop for TerminalGuard {
    fn drop(&mut self) {
        restore_terminal();
    }
}

fn restore_terminal() {
    // Best effort: there is no better place to report a failure to restore the terminal.
    let _ = execute!(io::stdout(), ResetColor, cursor::Show, terminal::LeaveAlternateScreen);
    let _ = terminal::disable_raw_mode();
}

/// Redraws on map events and stats until `q`, Esc, Ctrl-C or SIGTERM.
fn live(conn: &Connection, feed: &mut MapFeed, first: MapCopy) -> Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(signal, Arc::clone(&stop)).context("cannot install signal handler")?;
    }
    let stats_feed = conn.stats_feed()?;
    let (mut map, mut stats) = (first, stats_feed.latest()?);
    let _guard = TerminalGuard::enter()?;
    let mut dirty = true;
    while !stop.load(Ordering::Relaxed) {
        if dirty {
            let (cols, rows) = terminal::size().unwrap_or(FALLBACK_SIZE);
            compose(&map, stats.as_ref(), cols, rows).paint(&mut io::stdout().lock())?;
            dirty = false;
        }
        if quit_requested(&mut dirty)? {
            break;
        }
        feed.wait_event(EVENT_WAIT)?;
        if let Some(m) = feed.try_latest()? {
            map = m;
            dirty = true;
        }
        if let Some(s) = stats_feed.latest()? {
            stats = Some(s);
            dirty = true;
        }
    }
    Ok(())
}

/// Drains pending terminal events; true on `q`, Esc or Ctrl-C, `dirty` set on resize.
fn quit_requested(dirty: &mut bool) -> Result<bool> {
    while event::poll(Duration::ZERO)? {
        match event::read()? {
            Event::Key(k) if k.kind == KeyEventKind::Press => {
                let ctrl_c = k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
                if ctrl_c || matches!(k.code, KeyCode::Char('q') | KeyCode::Esc) {
                    return Ok(true);
                }
            }
            Event::Resize(..) => *dirty = true,
            _ => {}
        }
    }
    Ok(false)
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_status_line_shows_the_condition_shares_once_cells_have_one() {
        let mut map = MapCopy::synthetic(4, 2, &["asphalt", "grass"], 1);
        assert_eq!(condition_shares(&map), None, "no condition head");
        map.header.condition_count = 2;
        map.header.condition_names[0] = terraspec_ipc::encode_name("dry");
        map.header.condition_names[1] = terraspec_ipc::encode_name("wet");
        assert_eq!(condition_shares(&map), None, "no cell has a condition yet");
        let observed: Vec<usize> = (0..map.cells.len()).filter(|&i| map.cells[i].is_observed()).collect();
        for (n, &i) in observed.iter().enumerate() {
            map.cells[i].condition_id = u8::from(n % 3 == 0);
        }
        let wet = observed.len().div_ceil(3);
        let want = format!(
            "dry {:.0}% wet {:.0}%",
            100.0 * (observed.len() - wet) as f64 / observed.len() as f64,
            100.0 * wet as f64 / observed.len() as f64
        );
        assert_eq!(condition_shares(&map).as_deref(), Some(want.as_str()));
        assert!(status_text(&map, None).ends_with(&want));
    }

    use super::*;

    #[test]
    fn once_frame_fits_80x24_with_status_map_and_legend() {
        let mut map = MapCopy::synthetic(160, 160, &["asphalt", "grass", "gravel"], 0);
        map.header.robot_x = 0.1;
        map.header.robot_yaw = std::f64::consts::FRAC_PI_2;
        let text = compose(&map, None, 80, 24).to_plain();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 24);
        assert!(lines.iter().all(|l| l.chars().count() <= 80), "{text}");
        assert_eq!(lines[0], "#7 @(0.1,0.0) 90° | cells 25440/25600 | no stats yet");
        assert_eq!(lines[23], "q quits | A asphalt G grass R gravel | 0-9 friction | @ robot");
        // 160 cells into 40 blocks of 2 chars and 22 lines: blocks of 8 cells, 20×20 of them.
        assert_eq!(lines[1].chars().count(), 40);
        assert!(lines[1].starts_with("A9A9"), "top row high friction: {}", lines[1]);
        assert!(lines[20].contains("R0"), "bottom row low friction: {}", lines[20]);
        assert_eq!(text.matches("@^").count(), 1, "one robot, heading +y: {text}");
        assert!(lines[21].is_empty());
    }

    #[test]
    fn tiny_terminals_do_not_panic() {
        let map = MapCopy::synthetic(10, 10, &["a"], 0);
        for (c, r) in [(1, 1), (2, 2), (3, 5), (0, 0)] {
            let screen = compose(&map, None, c, r);
            assert!(screen.lines.len() <= usize::from(r.max(1)));
            assert!(screen.lines.iter().all(|l| l.len() == usize::from(c.max(1))));
        }
    }

    #[test]
    fn status_line_reports_stats() {
        let map = MapCopy::synthetic(10, 10, &["a"], 0);
        let mut stats = StatsSample { frames_processed: 42, cells_observed: 9, cells_total: 100, ..Default::default() };
        stats.stages[Stage::Inference as usize].p99_us = 2500.0;
        let text = compose(&map, Some(&stats), 120, 10).to_plain();
        assert!(text.contains("frames 42 | cells 9/100 | inf p50/p99 0.0/2.5 ms"), "{text}");
        stats.rejected[0] = 3;
        assert!(compose(&map, Some(&stats), 120, 10).to_plain().contains("frames 42 rej 3 | cells"));
    }

    #[test]
    fn robot_arrow_follows_heading() {
        assert_eq!(robot_glyphs(0.0)[1].ch, '>');
        assert_eq!(robot_glyphs(std::f64::consts::PI)[1].ch, '<');
        assert_eq!(robot_glyphs(-std::f64::consts::FRAC_PI_2)[1].ch, 'v');
    }
}
