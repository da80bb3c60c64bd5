"""`tilecast view`: an interactive viewer in the browser (viewer.server, aiohttp) and in Jupyter
(viewer.notebook, anywidget), both speaking one message protocol (viewer.session) to one render
worker (viewer.engine). The page is plain HTML/JS/CSS in viewer/static. Nothing here imports aiohttp
or anywidget until a server or widget is made. docs/viewer.md."""
