"""The muscle list acts on the row it highlights (issue 15 item 2), with real mouse and key input:
a click in a scrolled list selects the row under the pointer and the list does not jump; Delete,
Duplicate and Mirror act on that row; new muscles are selected and scrolled into view."""

from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtTest import QTest


def _click_row(qtbot, lw, row: int) -> None:
    it = lw.item(row)
    lw.scrollToItem(it)
    qtbot.wait(10)
    rect = lw.visualItemRect(it)
    assert lw.viewport().rect().contains(rect.center()), "row not on screen after scrolling"
    QTest.mouseClick(lw.viewport(), Qt.LeftButton, Qt.NoModifier, rect.center())
    qtbot.wait(10)


def _highlighted(lw) -> list[str]:
    return [it.data(Qt.UserRole) for it in lw.selectedItems()]


def test_click_in_a_scrolled_list_selects_the_row_under_the_pointer(window, qtbot):
    ctl, lw = window.ctl, window.muscle_panel.list
    n = lw.count()
    assert n > 20 and lw.verticalScrollBar().maximum() > 0, "the list must scroll for this test"
    for row in (n - 1, n // 2, 3, n - 5):
        _click_row(qtbot, lw, row)
        want = lw.item(row).data(Qt.UserRole)
        scroll = lw.verticalScrollBar().value()
        window.ctl.flush()
        qtbot.wait(20)  # let every queued rebuild run
        assert ctl.selected == want
        assert _highlighted(lw) == [want]
        assert lw.currentItem().data(Qt.UserRole) == want
        assert lw.verticalScrollBar().value() == scroll, "the list jumped"
        rect = lw.visualItemRect(lw.item(row))
        assert lw.viewport().rect().contains(rect.center())


def test_delete_key_and_buttons_act_on_the_highlighted_row(window, qtbot):
    ctl, mp = window.ctl, window.muscle_panel
    lw = mp.list
    n = lw.count()
    row = n - 3
    _click_row(qtbot, lw, row)
    victim = lw.item(row).data(Qt.UserRole)
    lw.setFocus()
    QTest.keyClick(lw, Qt.Key_Delete)
    qtbot.wait(20)
    assert victim not in ctl.muscles.names
    assert lw.count() == n - 1
    assert [lw.item(i).data(Qt.UserRole) for i in range(lw.count())] == ctl.muscles.names
    # duplicate the row now highlighted by a click: the copy is selected and visible
    _click_row(qtbot, lw, 2)
    src = lw.item(2).data(Qt.UserRole)
    QTest.mouseClick(mp.btn_dup, Qt.LeftButton)
    qtbot.wait(20)
    copy = ctl.selected
    assert copy != src and copy in ctl.muscles.names and copy.startswith(src)
    assert _highlighted(lw) == [copy]
    assert lw.viewport().rect().contains(lw.visualItemRect(lw.currentItem()).center())
    # mirror a left muscle far down the list: the mirror is selected and scrolled into view
    left = [r for r in range(lw.count()) if lw.item(r).data(Qt.UserRole).endswith("_l")][-1]
    _click_row(qtbot, lw, left)
    lw.scrollToTop()
    name = lw.item(left).data(Qt.UserRole)
    assert _highlighted(lw) == [name]
    QTest.mouseClick(mp.btn_mirror, Qt.LeftButton)
    qtbot.wait(20)
    mirrored = ctl.selected
    assert mirrored != name and mirrored in ctl.muscles.names
    assert _highlighted(lw) == [mirrored]
    assert lw.viewport().rect().contains(lw.visualItemRect(lw.currentItem()).center())
    # undo the mirror: the list follows, nothing left highlighted that does not exist
    ctl.undo_stack.undo()
    qtbot.wait(20)
    assert [lw.item(i).data(Qt.UserRole) for i in range(lw.count())] == ctl.muscles.names
    assert all(h in ctl.muscles.names for h in _highlighted(lw))


def test_the_list_taking_the_keyboard_focus_selects_no_muscle(window, qtbot):
    """Qt makes the first row current when a list with no current row gets the keyboard focus
    (tabbing in, or the focus coming back after a dialog): that is not a click, and no muscle
    is selected by it (a tester saw frontalis_medial_l selected out of nowhere)."""
    ctl, lw = window.ctl, window.muscle_panel.list
    window.activateWindow()
    other = window.viewport.plotter
    other.setFocus(Qt.OtherFocusReason)
    qtbot.waitUntil(other.hasFocus, timeout=3000)
    lw.setCurrentItem(None)
    ctl.select_muscle(None)
    qtbot.wait(10)
    lw.setFocus(Qt.TabFocusReason)
    qtbot.waitUntil(lw.hasFocus, timeout=3000)
    qtbot.wait(20)
    assert ctl.selected in (None, "") and not lw.selectedItems()
    # a click still selects; arrow keys move the selection with the current row
    _click_row(qtbot, lw, 2)
    assert ctl.selected == lw.item(2).data(Qt.UserRole)
    QTest.keyClick(lw, Qt.Key_Down)
    qtbot.wait(10)
    assert ctl.selected == lw.item(3).data(Qt.UserRole) == _highlighted(lw)[0]
