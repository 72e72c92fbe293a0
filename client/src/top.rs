//! `tactilectl top`: a terminal dashboard of the running loop (ratatui on crossterm), for a
//! plain terminal or ssh.
//!
//! What it shows, refreshed ten times a second: the servo's state and reason, the 19
//! electrodes (the daemon's tared, filtered readings from `servo/readings`, as bars), the latent
//! error with its trend over the last minute, the twist, the counters (cycles, misses, rejected
//! samples), the model in force and the loop's latency percentiles (from `stats`, once a
//! second). Keys: `e` enable, `d` disable, `t` capture the target, `x` clear it, `c` calibrate,
//! `q` or Ctrl-C quit. The terminal is restored on every exit (keys, SIGTERM, SIGHUP, an error).
//!
//! It is only another subscriber of the status and readings streams and a client of the control
//! service like `tactilectl` itself: a slow terminal loses frames, never slows the daemon.

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Bar, BarChart, BarGroup, Block, Paragraph, Sparkline};
use ratatui::{DefaultTerminal, Frame};
use tactile_ipc::services::Access;
use tactile_ipc::{
    ControlKind, ControlResponse, N_ELECTRODES, ServiceNames, ServoReadings, ServoStateCode,
    ServoStatus,
};

use crate::client::{Client, ClientError, StatusReader};
use crate::format;

/// Frames per second.
const REFRESH: Duration = Duration::from_millis(100);
/// Latent errors kept for the trend (one per frame: a minute).
const TREND: usize = 600;

/// A subscription to the daemon's tared, filtered readings (`servo/readings`).
pub(crate) struct ReadingsSub {
    // The port before its node: fields drop in order.
    pub(crate) port: iceoryx2::port::subscriber::Subscriber<ipc::Service, ServoReadings, ()>,
    _node: Node<ipc::Service>,
}

/// What the dashboard knows, updated each frame.
struct View {
    status: Option<ServoStatus>,
    status_at: Option<Instant>,
    /// The daemon's newest tared, filtered readings.
    readings: Option<ServoReadings>,
    trend: VecDeque<f64>,
    stats: Option<ControlResponse>,
    model: Option<ControlResponse>,
    /// The last key's request and what the daemon said.
    said: String,
    prefix: String,
}

impl View {
    fn take_status(&mut self, s: ServoStatus) {
        self.status = Some(s);
        self.status_at = Some(Instant::now());
    }

    fn frame_tick(&mut self) {
        if let Some(s) = self.status {
            if self.trend.len() == TREND {
                self.trend.pop_front();
            }
            self.trend.push_back(s.latent_error);
        }
    }
}

/// Run the dashboard on the daemon under `names` until `q`, Ctrl-C or SIGTERM.
pub fn run(names: &ServiceNames, timeout: Duration) -> Result<(), ClientError> {
    let reader = StatusReader::connect(names, false)?;
    let client = Client::connect(names, timeout)?;
    let readings = readings_subscriber(names)?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGHUP] {
        let _ = signal_hook::flag::register(sig, Arc::clone(&stop));
    }
    let mut view = View {
        status: None,
        status_at: None,
        readings: None,
        trend: VecDeque::with_capacity(TREND),
        stats: None,
        model: None,
        said: "keys: e enable  d disable  t capture target  x clear target  c calibrate  q quit"
            .into(),
        prefix: names.prefix().to_owned(),
    };
    // ratatui::init: raw mode, the alternate screen, and a panic hook that restores both.
    let mut terminal = ratatui::try_init()
        .map_err(|e| ClientError::BadInput(format!("top needs a terminal: {e}")))?;
    let out = event_loop(&mut terminal, &reader, &client, &readings, &mut view, &stop);
    ratatui::restore();
    out
}

pub(crate) fn readings_subscriber(names: &ServiceNames) -> Result<ReadingsSub, ClientError> {
    let node = crate::client::node(SignalHandlingMode::Disabled)?;
    let port = tactile_ipc::services::subscriber_with_buffer(
        &node,
        names,
        Access::Open,
        tactile_ipc::services::READINGS_VIEWER_BUFFER,
    )
    .map_err(|e| crate::client::open_error(names, e))?;
    Ok(ReadingsSub { port, _node: node })
}

fn event_loop(
    terminal: &mut DefaultTerminal,
    reader: &StatusReader,
    client: &Client,
    readings: &ReadingsSub,
    view: &mut View,
    stop: &AtomicBool,
) -> Result<(), ClientError> {
    let mut next_stats = Instant::now();
    let mut next_model = Instant::now();
    loop {
        while let Some(r) = readings
            .port
            .receive()
            .map_err(|e| ClientError::Ipc(format!("readings: {e:?}")))?
        {
            view.readings = Some(*r);
        }
        reader.drain(|s| view.take_status(*s))?;
        view.frame_tick();
        if Instant::now() >= next_stats {
            view.stats = client.exchange(client.new_request(ControlKind::Stats)).ok();
            next_stats = Instant::now() + Duration::from_secs(1);
        }
        if Instant::now() >= next_model {
            view.model = client
                .exchange(client.new_request(ControlKind::ModelInfo))
                .ok();
            next_model = Instant::now() + Duration::from_secs(5);
        }
        terminal
            .draw(|f| draw(f, view))
            .map_err(|e| ClientError::Ipc(format!("drawing: {e}")))?;
        let until = Instant::now() + REFRESH;
        while let Some(left) = until.checked_duration_since(Instant::now()) {
            if stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            if !event::poll(left.min(Duration::from_millis(50)))
                .map_err(|e| ClientError::Ipc(format!("terminal: {e}")))?
            {
                continue;
            }
            let Event::Key(key) =
                event::read().map_err(|e| ClientError::Ipc(format!("terminal: {e}")))?
            else {
                continue;
            };
            if key.kind != KeyEventKind::Press {
                continue;
            }
            let kind = match key.code {
                KeyCode::Char('q') | KeyCode::Esc => return Ok(()),
                KeyCode::Char('c') if key.modifiers.contains(KeyModifiers::CONTROL) => {
                    return Ok(());
                }
                KeyCode::Char('e') => ControlKind::Enable,
                KeyCode::Char('d') => ControlKind::Disable,
                KeyCode::Char('t') => ControlKind::SetTargetCapture,
                KeyCode::Char('x') => ControlKind::ClearTarget,
                KeyCode::Char('c') => ControlKind::Calibrate,
                _ => continue,
            };
            let name = format::kind_name(kind as u32);
            view.said = match client.exchange(client.new_request(kind)) {
                Ok(r) => format!("{name}: {}", format::response_text(&r).replace('\n', "  ")),
                Err(e) => format!("{name}: {e}"),
            };
        }
    }
}

fn state_colour(state: u32) -> Color {
    match ServoStateCode::from_repr(state) {
        Some(ServoStateCode::Servoing) => Color::Cyan,
        Some(ServoStateCode::TargetReached) => Color::Green,
        Some(ServoStateCode::Fault) => Color::Red,
        Some(ServoStateCode::NoContact) => Color::Yellow,
        _ => Color::Gray,
    }
}

fn draw(f: &mut Frame<'_>, view: &View) {
    let rows = Layout::vertical([
        Constraint::Length(3),
        Constraint::Min(12),
        Constraint::Length(7),
        Constraint::Length(8),
        Constraint::Length(3),
    ])
    .split(f.area());
    draw_state(f, rows[0], view);
    draw_electrodes(f, rows[1], view);
    draw_trend(f, rows[2], view);
    let cols =
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).split(rows[3]);
    draw_motion(f, cols[0], view);
    draw_loop(f, cols[1], view);
    f.render_widget(
        Paragraph::new(view.said.as_str()).block(Block::bordered().title(" last request ")),
        rows[4],
    );
}

fn draw_state(f: &mut Frame<'_>, area: Rect, view: &View) {
    let line = match &view.status {
        None => Line::from(format!(
            "waiting for tactiled's status (prefix {:?})",
            view.prefix
        )),
        Some(s) => {
            let stale = view
                .status_at
                .is_some_and(|t| t.elapsed() > Duration::from_secs(1));
            let state = format::state_name(s.state);
            let mut spans = vec![
                Span::styled(
                    format!(" {state} "),
                    Style::default()
                        .fg(Color::Black)
                        .bg(state_colour(s.state))
                        .add_modifier(Modifier::BOLD),
                ),
                Span::raw(format!(
                    "  reason {}  {}  target {}",
                    tactile_ipc::ServoReason::name_of(s.reason),
                    if s.enabled == 1 {
                        "enabled"
                    } else {
                        "disabled"
                    },
                    if s.has_target == 1 { "set" } else { "none" },
                )),
            ];
            if let Some(list) = tactile_ipc::failed_electrodes_text(s.failed_electrodes) {
                spans.push(Span::styled(
                    format!(
                        "  {list} FAILED ({})",
                        tactile_ipc::electrode_fault_text(s.electrode_fault)
                    ),
                    Style::default().fg(Color::Red).add_modifier(Modifier::BOLD),
                ));
            }
            if stale {
                spans.push(Span::styled(
                    "  (no status for over a second: is tactiled running?)",
                    Style::default().fg(Color::Red),
                ));
            }
            Line::from(spans)
        }
    };
    f.render_widget(
        Paragraph::new(line)
            .block(Block::bordered().title(format!(" tactilectl top: {} ", view.prefix))),
        area,
    );
}

fn draw_electrodes(f: &mut Frame<'_>, area: Rect, view: &View) {
    let title = " electrodes: the daemon's tared, filtered readings (|counts|) ";
    let block = Block::bordered().title(title);
    let Some(r) = view.readings else {
        f.render_widget(
            Paragraph::new("no readings from tactiled yet").block(block),
            area,
        );
        return;
    };
    let deltas: Vec<u64> = r.filtered.iter().map(|v| v.abs().round() as u64).collect();
    let bars: Vec<Bar<'_>> = deltas
        .iter()
        .enumerate()
        .map(|(i, &d)| {
            Bar::default()
                .value(d)
                .label(Line::from(format!("{}", i + 1)))
                .text_value(format!("{d}"))
        })
        .collect();
    let width = (area.width.saturating_sub(2) / N_ELECTRODES as u16).saturating_sub(1);
    let chart = BarChart::default()
        .block(block)
        .bar_width(width.clamp(1, 6))
        .bar_gap(1)
        .bar_style(Style::default().fg(Color::Cyan))
        .value_style(Style::default().fg(Color::Black).bg(Color::Cyan))
        .data(BarGroup::default().bars(&bars))
        // Scaled to the largest, but never so that a few counts of noise fill the panel.
        .max(deltas.iter().copied().max().unwrap_or(0).max(20));
    f.render_widget(chart, area);
}

fn draw_trend(f: &mut Frame<'_>, area: Rect, view: &View) {
    let now = match view.status.map(|s| s.latent_error) {
        Some(e) if e.is_finite() => format!("{e:.4}"),
        _ => "- (no target)".to_owned(),
    };
    let finite: Vec<f64> = view
        .trend
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .collect();
    let top = finite.iter().copied().fold(0.0, f64::max).max(1e-6);
    // Scaled to the largest in view; the newest on the right.
    let data: Vec<u64> = view
        .trend
        .iter()
        .map(|v| {
            if v.is_finite() {
                (v / top * 100.0) as u64
            } else {
                0
            }
        })
        .collect();
    let width = usize::from(area.width.saturating_sub(2));
    let shown = &data[data.len().saturating_sub(width)..];
    let title =
        format!(" latent error |z* - z|: now {now}, largest in view {top:.4} (last minute) ");
    f.render_widget(
        Sparkline::default()
            .block(Block::bordered().title(title))
            .data(shown)
            .max(100)
            .style(Style::default().fg(Color::Magenta)),
        area,
    );
}

fn draw_motion(f: &mut Frame<'_>, area: Rect, view: &View) {
    let lines: Vec<Line<'_>> = match &view.status {
        None => vec![Line::from("-")],
        Some(s) => vec![
            Line::from(format!(
                "linear  (mm/s)  {:>8.2} {:>8.2} {:>8.2}",
                s.twist[0] * 1e3,
                s.twist[1] * 1e3,
                s.twist[2] * 1e3
            )),
            Line::from(format!(
                "angular (mrad/s){:>8.2} {:>8.2} {:>8.2}",
                s.twist[3] * 1e3,
                s.twist[4] * 1e3,
                s.twist[5] * 1e3
            )),
            Line::from(format!(
                "latent          {:>8.4} {:>8.4} {:>8.4}",
                s.latent[0], s.latent[1], s.latent[2]
            )),
            Line::from(format!(
                "target          {:>8.4} {:>8.4} {:>8.4}",
                s.target[0], s.target[1], s.target[2]
            )),
            Line::from(format!("pressure        {:>8.1} counts", s.pressure)),
        ],
    };
    f.render_widget(
        Paragraph::new(lines).block(Block::bordered().title(" twist (base frame), latent ")),
        area,
    );
}

fn draw_loop(f: &mut Frame<'_>, area: Rect, view: &View) {
    let mut lines = Vec::new();
    if let Some(s) = &view.status {
        lines.push(Line::from(format!(
            "cycles {}  misses {}  rejected {}",
            s.cycles, s.deadline_misses, s.rejected_samples
        )));
    }
    if let Some(r) = &view.stats {
        let us = |ns: u64| ns as f64 / 1e3;
        lines.push(Line::from(format!(
            "latency µs  p50 {:.0}  p99 {:.0}  p99.9 {:.0}  max {:.0}",
            us(r.latency_ns[0]),
            us(r.latency_ns[1]),
            us(r.latency_ns[2]),
            us(r.latency_ns[3])
        )));
        lines.push(Line::from(format!(
            "compute µs  p50 {:.1}  p99 {:.1}",
            us(r.compute_ns[0]),
            us(r.compute_ns[1])
        )));
    }
    match &view.model {
        Some(m) => {
            for l in format::model_text(m).lines().take(3) {
                lines.push(Line::from(l.to_owned()));
            }
        }
        None => lines.push(Line::from("model: (no answer from the control service)")),
    }
    f.render_widget(
        Paragraph::new(lines).block(Block::bordered().title(" loop, model ")),
        area,
    );
}
