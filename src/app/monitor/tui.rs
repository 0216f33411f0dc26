//! The live table of `cangate monitor` (ratatui on crossterm): the screen, the keys, and the
//! guard that gives the terminal back on every way out.

use std::io::Stdout;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use ratatui::Terminal;
use ratatui::backend::CrosstermBackend;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::crossterm::{cursor, execute, terminal};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::Paragraph;

use super::{COLUMNS, Feed, Pumped, Row, View, row_prefix};
use crate::exit;

/// How often the table is redrawn and the keys polled.
const TICK: Duration = Duration::from_millis(100);

/// Raw mode and the alternate screen, undone when dropped (a return, an error, a panic).
struct Screen;

impl Screen {
    fn enter() -> anyhow::Result<Screen> {
        terminal::enable_raw_mode()?;
        let screen = Screen;
        execute!(
            std::io::stdout(),
            terminal::EnterAlternateScreen,
            cursor::Hide
        )?;
        // A panic prints its message on the restored screen, not into the alternate one.
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            restore();
            previous(info);
        }));
        Ok(screen)
    }
}

fn restore() {
    let _ = execute!(
        std::io::stdout(),
        terminal::LeaveAlternateScreen,
        cursor::Show
    );
    let _ = terminal::disable_raw_mode();
}

impl Drop for Screen {
    fn drop(&mut self) {
        restore();
    }
}

/// The keyboard's state: paused, editing the filter.
#[derive(Default)]
struct Keys {
    paused: bool,
    editing: Option<String>,
    quit: bool,
}

/// Runs the table until `q`, Ctrl-C, a stop signal or a failing bus; the exit code.
pub fn run(mut feed: Feed, view: &mut View) -> anyhow::Result<u8> {
    let stop = Arc::new(AtomicBool::new(false));
    let _signals = watch_signals(&stop);
    let screen = Screen::enter()?;
    let mut term = Terminal::new(CrosstermBackend::new(std::io::stdout()))?;
    let mut keys = Keys::default();
    let mut frozen: Option<(u64, Vec<Row>)> = None;
    let mut ended = false;
    loop {
        // Paused, live buses are still counted (a file's clock stands still): only the
        // table is frozen.
        let (now, state) = feed.pump(&mut view.traffic);
        match state {
            Pumped::End => {
                // A file's clock stops at its end: the ages and the load stay the recording's.
                if !ended {
                    feed.set_paused(true);
                }
                ended = true;
            }
            Pumped::Failed(e) => {
                drop(term);
                drop(screen);
                eprintln!("error: {e}");
                return Ok(exit::RUNTIME);
            }
            Pumped::More => {}
        }
        if !keys.paused {
            frozen = Some((now, view.rows(now)));
        }
        let marker = match (keys.paused, ended) {
            (true, _) => "  PAUSED",
            (false, true) => "  END (q quits)",
            (false, false) => "",
        };
        draw(&mut term, view, &keys, frozen.as_ref(), marker)?;
        if stop.load(Ordering::Relaxed) {
            break;
        }
        if event::poll(TICK)? {
            let was_paused = keys.paused;
            let filter_before = view.filter.clone();
            handle(event::read()?, &mut keys, view);
            if keys.paused != was_paused && !ended {
                feed.set_paused(keys.paused);
            }
            if keys.paused && view.filter != filter_before {
                // A filter applied while paused shows on the frozen table too.
                let at = frozen.as_ref().map_or(now, |f| f.0);
                frozen = Some((at, view.rows(at)));
            }
        }
        if keys.quit {
            break;
        }
    }
    Ok(exit::OK)
}

/// A thread that sets `stop` on SIGINT, SIGTERM, SIGHUP or SIGQUIT (Ctrl-C in raw mode
/// arrives as a key instead). When the terminal itself is gone (SIGHUP: a closed tmux, a
/// dropped SSH session), crossterm's key poll reads end-of-file and never returns, so the
/// loop would spin on: if the process has not ended a second after the signal, this thread
/// ends it (there is no terminal left to restore, but raw mode is left as a courtesy).
fn watch_signals(stop: &Arc<AtomicBool>) -> Option<std::thread::JoinHandle<()>> {
    let stop = Arc::clone(stop);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .ok()?;
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            rt.block_on(crate::app::shutdown_signal());
            stop.store(true, Ordering::Relaxed);
            std::thread::sleep(Duration::from_secs(1));
            let _ = terminal::disable_raw_mode();
            std::process::exit(i32::from(exit::OK));
        })
        .ok()
}

fn handle(ev: Event, keys: &mut Keys, view: &mut View) {
    let Event::Key(k) = ev else {
        return;
    };
    if k.kind != KeyEventKind::Press {
        return;
    }
    if k.modifiers.contains(KeyModifiers::CONTROL) && k.code == KeyCode::Char('c') {
        keys.quit = true;
        return;
    }
    if let Some(text) = keys.editing.as_mut() {
        match k.code {
            KeyCode::Enter => {
                view.filter = keys.editing.take().unwrap_or_default();
            }
            KeyCode::Esc => {
                keys.editing = None;
                view.filter.clear();
            }
            KeyCode::Backspace => {
                text.pop();
            }
            KeyCode::Char(c) => text.push(c),
            _ => {}
        }
        return;
    }
    match k.code {
        KeyCode::Char('q') | KeyCode::Esc => keys.quit = true,
        KeyCode::Char(' ') => keys.paused = !keys.paused,
        KeyCode::Char('/') => keys.editing = Some(String::new()),
        KeyCode::Char('c') => view.traffic.clear(),
        _ => {}
    }
}

fn draw(
    term: &mut Terminal<CrosstermBackend<Stdout>>,
    view: &View,
    keys: &Keys,
    rows: Option<&(u64, Vec<Row>)>,
    marker: &str,
) -> anyhow::Result<()> {
    let now = rows.map_or(0, |r| r.0);
    let mut lines: Vec<Line> = view
        .header(now, marker)
        .into_iter()
        .map(|h| Line::from(h).style(Style::new().add_modifier(Modifier::BOLD)))
        .collect();
    lines.push(Line::from(match &keys.editing {
        Some(t) => format!("filter (Enter applies, Esc drops): {t}_"),
        None => "keys: / filter, space pause, c clear, q quit".to_string(),
    }));
    lines.push(Line::from(COLUMNS).style(Style::new().add_modifier(Modifier::REVERSED)));
    for r in rows.map_or(&[][..], |r| &r.1[..]) {
        lines.push(row_line(r));
    }
    term.draw(|f| f.render_widget(Paragraph::new(lines), f.area()))?;
    Ok(())
}

fn row_line(r: &Row) -> Line<'static> {
    let base = if r.stale {
        Style::new().fg(Color::Red)
    } else {
        Style::new()
    };
    let mut spans = vec![Span::styled(row_prefix(r), base)];
    for (i, (hex, changed)) in r.data.iter().enumerate() {
        if i > 0 {
            spans.push(Span::raw(" "));
        }
        let style = if *changed {
            Style::new()
                .fg(Color::Yellow)
                .add_modifier(Modifier::BOLD | Modifier::REVERSED)
        } else {
            base
        };
        spans.push(Span::styled(hex.clone(), style));
    }
    if !r.signals.is_empty() {
        spans.push(Span::styled(format!("  {}", r.signals), base));
    }
    Line::from(spans)
}
