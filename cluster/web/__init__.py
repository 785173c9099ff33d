"""The web view: a running swarm watched live, and any finished run replayed.

    server.py   the aiohttp application: the token, the routes, the stream
    live.py     a running run's view: the supervisor's rows (its `view`
                verb), the committed positions and events as the files grow
    replay.py   a finished run's view, read once: the state at any frame
    lanes.py    each node's role over time, as segments (live and replay)
    tail.py     a growing CSV file read as it grows, whole lines only
    control.py  the supervisor's control socket, asked from asyncio
    static/     the page: one HTML file, one script, one style sheet, no
                build step and nothing fetched from elsewhere

The view is served on 127.0.0.1 only.  Like Jupyter, each view draws a
random token; every /api/* request must carry it (`Authorization: Bearer`
or `?token=`), and the page itself is given it in its URL.  Actions are
POSTs with a JSON body, so a page of another origin cannot trigger one
(a cross-origin POST of JSON needs a preflight nobody here answers), and
an action is carried out by the supervisor's own verb handling -- the very
request `rafting-cluster kill` sends -- so its outcome is the CLI verb's.
"""
