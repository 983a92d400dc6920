"""The dashboard's Connection tab: the port list, Connect / Disconnect, the module's HELLO and link counters.

`ConnectionTab` is a mixin of `seres_hil.ui.dashboard.Dashboard` (moved out of dashboard.py as it was): its
buttons hand requests to the ``Session``; ``_render_identity`` and ``_render_counters`` run on the refresh.
"""

from __future__ import annotations

import viser

from ..link import available_ports
from .dashboard_state import DashboardState

__all__ = ["MOCK_URL_HINT", "ConnectionTab"]

MOCK_URL_HINT = "mock://?preset=bench&source=17,17&seed=1&time_scale=0"


class ConnectionTab(DashboardState):
    """The Connection tab of a `Dashboard`: see the module docstring."""

    # -- connection ------------------------------------------------------------------------------------
    def _port_options(self, hint: str | None) -> list[str]:
        opts = list(dict.fromkeys([*(p for p in [hint] if p), *available_ports(), MOCK_URL_HINT]))
        return opts

    def _gui_connection(self, port_hint: str | None) -> None:
        gui = self.server.gui
        opts = self._port_options(port_hint)
        self.port_dd = gui.add_dropdown(
            "Ports",
            tuple(opts),
            initial_value=opts[0],
            hint="serial ports that exist (ptys are not listed) and a mock URL",
        )
        self.port_text = gui.add_text("Port or URL", initial_value=opts[0])
        refresh = gui.add_button("Refresh ports", icon=viser.Icon.REFRESH)
        self.connect_btn = gui.add_button("Connect", icon=viser.Icon.PLUG_CONNECTED, color="green")
        self.disconnect_btn = gui.add_button("Disconnect", icon=viser.Icon.PLUG_X)
        self.identity_md = gui.add_markdown("Not connected.")
        self.counters_md = gui.add_markdown("")

        @self.port_dd.on_update
        def _(_e: viser.GuiEvent) -> None:
            self.port_text.value = self.port_dd.value  # type: ignore[misc]  # viser 1.1.1 types this setter read-only

        @refresh.on_click
        def _(_e: viser.GuiEvent) -> None:
            o = self._port_options(self.session.port or port_hint)
            self.port_dd.options = tuple(o)

        @self.connect_btn.on_click
        def _(e: viser.GuiEvent) -> None:
            self._tell(e, self.session.connect(self.port_text.value, client=e.client_id))

        @self.disconnect_btn.on_click
        def _(e: viser.GuiEvent) -> None:
            self._tell(e, self.session.disconnect(client=e.client_id))

    def _render_identity(self) -> None:
        ident = self.session.identity
        if not ident:
            self.identity_md.content = "Not connected."
            return
        rows = "".join(f"| {k} | {v} |\n" for k, v in ident.items())
        self.identity_md.content = f"**Module on** `{self.session.port}`\n\n| HELLO | |\n|---|---|\n{rows}"

    def _render_counters(self) -> None:
        mod = self.session.module
        if mod is None:
            self.counters_md.content = ""
            return
        c = mod.counters
        self.counters_md.content = (
            "| link | count |\n|---|---|\n"
            f"| frames tx / rx | {c.frames_tx} / {c.frames_rx} |\n| CRC errors | {c.crc_errors} |\n"
            f"| framing errors | {c.framing_errors} |\n| retries | {c.retries} |\n| timeouts | {c.timeouts} |\n"
            f"| lost samples | {c.lost_samples} |\n| sweep restarts | {c.sweep_restarts} |\n"
            f"| resets seen | {c.resets_seen} |"
        )
